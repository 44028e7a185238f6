"""The emulated Wi-Fi's spec (groundstation/impairment.py), its config option and its nftables table."""

from __future__ import annotations

import pytest

from firmware_bridge.shared.typed_config import ConfigError
from groundstation.config import load_config
from groundstation.emulator.link_net import missing, nft_rules
from groundstation.impairment.spec import PROFILES, ImpairmentError, Outage, parse_impairment


def test_terms_are_read_with_their_units():
    imp = parse_impairment("loss=5%,delay=20ms,jitter=10ms,burst=50ms/2s,blackout=1s@12s,blackout=200ms@5s")
    assert imp.loss == pytest.approx(0.05)
    assert (imp.delay_s, imp.jitter_s) == pytest.approx((0.020, 0.010))
    assert (imp.burst_s, imp.burst_every_s) == pytest.approx((0.05, 2.0))
    assert imp.blackouts == (Outage(5.0, 0.2), Outage(12.0, 1.0))  # in time order
    assert imp.needs_relay


def test_jitter_alone_is_centred_so_no_chunk_is_early():
    imp = parse_impairment("jitter=8ms")
    assert imp.delay_s == pytest.approx(0.008)


def test_loss_and_blackouts_need_no_relay():
    assert not parse_impairment("loss=20%,blackout=1s@3s").needs_relay


@pytest.mark.parametrize("name", sorted(PROFILES))
def test_every_profile_parses_and_says_what_it_models(name):
    imp = parse_impairment(name)
    assert imp.spec == PROFILES[name][0]
    assert len(PROFILES[name][1]) > 40
    assert imp.describe() != "none"


def test_blackout_profiles_are_either_side_of_the_bridge_timeout():
    assert parse_impairment("blackout-200ms").blackouts[0].duration_s < 0.25 < parse_impairment("blackout-1s").blackouts[0].duration_s


@pytest.mark.parametrize(("spec", "words"), [
    ("loss=5", "percentage"), ("loss=100%", "below 100"), ("delay=20", "duration"), ("burst=50ms", "LENGTH/EVERY"),
    ("blackout=1s", "LENGTH@START"), ("blackout=0ms@1s", "above 0"), ("rate=1mbit", "unknown term"),
    ("wifi-great", "profiles"), ("loss=1%,loss=2%", "given twice"), ("", "empty"),
])
def test_a_bad_spec_says_what_was_expected(spec, words):
    with pytest.raises(ImpairmentError, match=words):
        parse_impairment(spec)


def test_the_config_option_names_its_key():
    assert load_config(overrides={"emulator": {"link": {"impairment": "wifi-bad"}}}).emulator.link.impairment == "wifi-bad"
    with pytest.raises(ConfigError) as err:
        load_config(overrides={"emulator": {"link": {"impairment": "loss=five"}}})
    assert err.value.path == "emulator.link.impairment"
    assert "percentage" in err.value.message


def test_bursts_are_a_seeded_poisson_schedule():
    imp = parse_impairment("burst=50ms/2s,blackout=300ms@10s")
    a, b, c = imp.outages(600, seed=1), imp.outages(600, seed=1), imp.outages(600, seed=2)
    assert a == b and a != c
    bursts = [o for o in a if o.duration_s == pytest.approx(0.05)]
    assert 200 <= len(bursts) <= 400  # ~300 in 600 s at one per 2 s
    assert Outage(10.0, 0.3) in a
    starts = [o.start_s for o in a]
    assert starts == sorted(starts)


def test_the_nft_table_drops_ip_at_random_both_ways_and_has_empty_outage_chains():
    text = nft_rules(parse_impairment("loss=5%"), "gl1n")
    assert text.count("numgen random mod 1000000 < 50000 counter drop") == 2
    assert 'hook ingress device "gl1n"' in text and 'hook egress device "gl1n"' in text
    assert "meta protocol ip" in text  # ARP passes: a lost ARP reply is not what Wi-Fi loss looks like
    assert "numgen" not in nft_rules(parse_impairment("blackout=1s@1s"), "gl1n")


def test_what_is_missing_is_named(monkeypatch):
    import groundstation.emulator.link_net as net

    monkeypatch.setattr(net, "_cap_net_admin", lambda: False)
    monkeypatch.setattr(net.shutil, "which", lambda name: None)
    lacking = " ".join(missing())
    assert "CAP_NET_ADMIN" in lacking and "iproute2" in lacking and "apt-get install nftables" in lacking


def test_create_without_what_it_needs_raises_naming_it(monkeypatch):
    import groundstation.emulator.link_net as net

    monkeypatch.setattr(net, "missing", lambda: ["root or CAP_NET_ADMIN (network namespaces and nftables rules)"])
    with pytest.raises(net.LinkUnavailable, match=r"emulator\.link\.impairment needs root or CAP_NET_ADMIN"):
        net.LinkNetwork(parse_impairment("loss=1%")).create()
