"""Functions over 60 lines in groundstation/ and firmware_bridge/ (tools/long_functions.py): only those listed here,
each with its reason, and no more than LIMIT. Shortening one means taking it off the list (the test says so)."""

from __future__ import annotations

from tools.long_functions import LIMIT as LINES
from tools.long_functions import long_functions

# path::qualified name -> why it is still long. Issue 21's target is at most 5; shortening one means taking it off.
ALLOWED: dict[str, str] = {
    "groundstation/control/nmpc_rti.py::RtiNmpc._build": "one CasADi graph: splitting it scatters the formulation",
    "groundstation/control/nmpc.py::IpoptNmpc._build": "one CasADi NLP: splitting it scatters the formulation",
    "groundstation/records.py::_build_decoder": "generates every record's decoder at import (one code path)",
}
LIMIT = len(ALLOWED)


def test_only_the_listed_functions_are_long_and_no_more_than_the_limit():
    found = {f.key: f for f in long_functions()}
    unlisted = sorted(f"{f.key} ({f.lines} lines)" for key, f in found.items() if key not in ALLOWED)
    assert not unlisted, f"functions over {LINES} lines: shorten them (or list one with its reason): {unlisted}"
    shortened = sorted(key for key in ALLOWED if key not in found)
    assert not shortened, f"now {LINES} lines or fewer: take them off ALLOWED: {shortened}"
    assert len(found) <= LIMIT


def test_the_counter_measures_from_the_first_decorator_to_the_last_line(tmp_path):
    source = tmp_path / "m.py"
    body = "\n".join(f"    x{i} = {i}" for i in range(60))
    source.write_text(f"import functools\n\n\n@functools.cache\ndef long():\n{body}\n\n\nclass C:\n    def short(self):\n"
                      f"        return 1\n")
    (found,) = long_functions([tmp_path])
    assert (found.name, found.line, found.lines) == ("long", 4, 62)  # decorator + def + 60 lines
    assert long_functions([tmp_path], limit=62) == []
