"""Who may send what to whom on the link, written once, and every process's Zenoh ACL derived from it.

A **flow** is one role sending keys to another: the sender puts them (or declares liveliness tokens on them) and the
receiver subscribes (or watches the tokens). `flows(link, id)` lists every flow of blimp <id>; docs/security.md
section 3 is its table. Each process's access control (Zenoh's, by certificate common name, default deny) follows
from the flows:

- an **endpoint** (the bridge, the station) lets a role in what that role sends it (ingress `put` of the keys,
  `liveliness_token` of the tokens) and tells it of its subscriptions (egress `declare_subscriber`, and
  `declare_liveliness_subscriber` / `liveliness_query` on the tokens it watches); and it sends a role what the role
  receives from it (egress `put`, `liveliness_token`), learning of the role's subscriptions (the same messages,
  ingress). Nothing else passes, and a dropped message leaves no trace the application sees. Peers learn of tokens
  without the liveliness messages; a client of a router hears of a token only through them (measured: without them
  the bridge never sees the station's token through a router, and refuses every command as `no ground station`);
- the **router** (`link.topology: router`) applies both halves of every flow on its own links, per certificate:
  ingress from the sender, egress to the receiver. It is the only place that still sees who sent a message: behind
  it every endpoint has a single link, to the router, whose certificate is `router`;
- so an endpoint behind a router gives the `router` subject exactly the union of what every other role may send it
  and receive from it (and nothing when the topology is direct: a router certificate then counts as any lab
  certificate, e-stops only).

Keys are exact, with one exception: a fleet dashboard subscribes to `blimp/*/telemetry`. Zenoh allows a declaration
only when a rule's key expression *includes* it (`nodes_including` in zenoh's `authorization.rs`), so the exact
rules `blimp/01/telemetry`, ... silently drop that subscriber; the rule for the telemetry *subscription* names the
wildcard too. It gives no data by itself: every telemetry put still passes an exact egress rule per blimp.
A wildcard in a put rule would be a different matter (`blimp/01/*` covers `blimp/01/cmd`), and there is none.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from firmware_bridge.shared.keys import blimp_keys, fleet_telemetry
from firmware_bridge.shared.security import (
    BRIDGE_PREFIX,
    DASHBOARD,
    EMULATOR,
    GROUNDSTATION,
    ROUTER,
    bridge_role,
    operator_of,
    operator_role,
)
from firmware_bridge.shared.settings import LinkSettings

ANY = "any lab certificate"  # a flow's sender: every peer on a TLS link (its certificate chains to the lab CA)
ALL_AUTHENTICATED = "any_authenticated"  # that subject's id in the ACLs

# Zenoh's ACL message names, and the short names of our rule ids (gs_in_put: ingress puts from the ground station).
PUT = "put"
DECLARE_SUBSCRIBER = "declare_subscriber"
TOKEN = "liveliness_token"
LIVELINESS_SUBSCRIBER = "declare_liveliness_subscriber"
LIVELINESS_QUERY = "liveliness_query"
_SHORT = {PUT: "put", DECLARE_SUBSCRIBER: "sub", TOKEN: "token", LIVELINESS_SUBSCRIBER: "watch", LIVELINESS_QUERY: "ask"}


@dataclass(frozen=True)
class Flow:
    """`sender` puts `puts` and declares the liveliness tokens `tokens`; `receiver` subscribes to and watches them.

    `subscriptions`: key expressions the receiver may also declare its subscriber on (the fleet dashboard's
    wildcard); they widen no put.
    """

    sender: str  # a role (certificate common name), or ANY
    receiver: str
    puts: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()
    subscriptions: tuple[str, ...] = ()


def flows(link: LinkSettings, blimp_id: str) -> list[Flow]:
    """Every flow of blimp `blimp_id` (docs/security.md section 3). The viewers (`dashboard`, every
    `operator-<name>` of `link.operators`) get the telemetry and the bridge's status; only an operator puts requests,
    each on its own key (blimp/<id>/operator/<name>), so the key tells the station whose certificate asked."""
    k = blimp_keys(link, blimp_id)
    bridge = bridge_role(blimp_id)
    viewers = [DASHBOARD, *(operator_role(name) for name in link.operators)]
    out = [
        Flow(GROUNDSTATION, bridge, puts=(k.cmd, k.estop), tokens=(k.alive_groundstation,)),
        Flow(bridge, GROUNDSTATION, puts=(k.imu, k.status, k.timing), tokens=(k.alive_bridge,)),
        Flow(EMULATOR, GROUNDSTATION, puts=(k.truth,)),
        # The station flying the blimp tells the stations flying the rest of the fleet where it is (fleet shards):
        # only a station certificate may put it, as only one may put commands.
        Flow(GROUNDSTATION, GROUNDSTATION, puts=(k.state,)),
    ]
    for viewer in viewers:
        out += [Flow(bridge, viewer, puts=(k.status,), tokens=(k.alive_bridge,)),
                Flow(GROUNDSTATION, viewer, puts=(k.telemetry,), subscriptions=(fleet_telemetry(link),)),
                Flow(GROUNDSTATION, viewer, puts=(k.state,))]
    for name in link.operators:
        # The station subscribes to blimp/<id>/operator/* once; each operator may put its own key only.
        out.append(Flow(operator_role(name), GROUNDSTATION, puts=(k.operator_request(name),),
                        subscriptions=(k.operators,)))
    # Stopping the fans must never depend on a role: any lab certificate may put an e-stop.
    out += [Flow(ANY, bridge, puts=(k.estop,)), Flow(ANY, GROUNDSTATION, puts=(k.estop,))]
    return out


def subject_id(role: str) -> str:
    """The ACL subject id of a role: gs, dash, op_<name>, emu, router, br<id>, any_authenticated."""
    if role == ANY:
        return ALL_AUTHENTICATED
    if role.startswith(BRIDGE_PREFIX):
        return f"br{role[len(BRIDGE_PREFIX):]}"
    if (name := operator_of(role)) is not None:
        return f"op_{name}"
    return {GROUNDSTATION: "gs", DASHBOARD: "dash", EMULATOR: "emu", ROUTER: "router"}[role]


def _subject_match(role: str) -> dict[str, Any]:
    if role == ANY:
        return {"link_protocols": ["tls", "quic"]}
    return {"cert_common_names": [role]}


class AclBuilder:
    """Allow rules by subject, flow direction and message; `acl()` is the `access_control` section."""

    def __init__(self) -> None:
        self._roles: dict[str, str] = {}  # subject id -> role
        self._keys: dict[tuple[str, str, str], dict[str, None]] = {}  # (subject, in/out, message) -> keys, in order

    def allow(self, role: str, flow: str, message: str, keys: Iterable[str]) -> None:
        keys = list(keys)
        if not keys:
            return
        sid = subject_id(role)
        self._roles[sid] = role
        bucket = self._keys.setdefault((sid, flow, message), {})
        bucket.update(dict.fromkeys(keys))

    def receive_from(self, role: str, f: Flow) -> None:
        """This process receives flow `f` from `role` (its sender, or the router that forwards it)."""
        self._flow(role, f, data="ingress", declarations="egress")

    def send_to(self, role: str, f: Flow) -> None:
        """This process sends flow `f` to `role` (its receiver, or the router that forwards it)."""
        self._flow(role, f, data="egress", declarations="ingress")

    def _flow(self, role: str, f: Flow, *, data: str, declarations: str) -> None:
        # The data travels one way; the receiver's subscriptions and token watches travel the other.
        self.allow(role, data, PUT, f.puts)
        self.allow(role, data, TOKEN, f.tokens)
        self.allow(role, declarations, DECLARE_SUBSCRIBER, (*f.puts, *f.subscriptions))
        self.allow(role, declarations, LIVELINESS_SUBSCRIBER, f.tokens)
        self.allow(role, declarations, LIVELINESS_QUERY, f.tokens)

    def acl(self) -> dict[str, Any]:
        rules = []
        policies: dict[str, list[str]] = {}
        for (sid, flow, message), keys in self._keys.items():
            rule_id = f"{sid}_{'in' if flow == 'ingress' else 'out'}_{_SHORT[message]}"
            rules.append({"id": rule_id, "permission": "allow", "flows": [flow], "messages": [message],
                          "key_exprs": list(keys)})
            policies.setdefault(sid, []).append(rule_id)
        return {
            "enabled": True,
            "default_permission": "deny",
            "rules": rules,
            "subjects": [{"id": sid, **_subject_match(role)} for sid, role in self._roles.items()],
            "policies": [{"id": f"{sid}_policy", "subjects": [sid], "rules": ids} for sid, ids in policies.items()],
        }


def endpoint_acl(link: LinkSettings, role: str, blimps: Sequence[str], neighbours: Sequence[str] = ()) -> dict[str, Any]:
    """The ACL of an endpoint of `role` (a bridge, the station) for the flows of `blimps` it takes part in; with
    `link.topology: router` also the `router` subject: everything the endpoint may receive or send, from or to
    anyone. `neighbours`: blimps another endpoint of the same role flies (another station's fleet shard), whose
    flows between the two (the shared state) this one receives."""
    via_router = link.topology == "router"
    b = AclBuilder()

    def allow(add: Callable[[str, Flow], None], who: str, f: Flow) -> None:
        add(who, f)
        if via_router:  # behind a router every flow comes from, or goes to, the router too
            add(ROUTER, f)

    for blimp_id in neighbours:
        for f in flows(link, blimp_id):
            if f.sender == f.receiver == role:
                allow(b.receive_from, role, f)
    for blimp_id in blimps:
        for f in flows(link, blimp_id):
            if f.sender == f.receiver == role:
                allow(b.send_to, role, f)
            if f.receiver == role and f.sender != role:
                allow(b.receive_from, f.sender, f)
            if f.sender == role and f.receiver != role:
                allow(b.send_to, f.receiver, f)
    return b.acl()


def bridge_acl(link: LinkSettings, blimp_id: str) -> dict[str, Any]:
    """The bridge's ACL (ingress: what arrives from the subject; egress: what the bridge sends it).

    - groundstation: may put commands and e-stops, declare its liveliness token and subscribe to the IMU, the
      status and the command timing; receives those, the bridge's token and the command/e-stop subscriptions;
    - dashboard: may subscribe to the status (and receives it and the bridge's token), never commands;
    - any peer with a lab certificate (a TLS link; on a TLS listener the client certificate is verified against the
      lab CA): may put an e-stop;
    - router (link.topology: router): all of the above, which the router has already checked per sender.
    Everything else is dropped (default deny), without any trace the application sees.
    """
    return endpoint_acl(link, bridge_role(blimp_id), [blimp_id])


def station_acl(link: LinkSettings, blimps: Sequence[str], neighbours: Sequence[str] = ()) -> dict[str, Any]:
    """The ground station's ACL, for the blimps it flies.

    - bridge-<id>: only its own blimp's IMU, status, command timing and liveliness token reach the station; it
      receives that blimp's commands, e-stops and the station's token (a certificate of another blimp, or a server
      with a public certificate at the bridge's address, gets nothing and gives nothing);
    - dashboard: may put e-stops and subscribe to the telemetry (one blimp's, or every blimp's with the fleet
      wildcard); never an operator request;
    - operator-<name> (each name of `link.operators`): as the dashboard, and may put operator requests on its own key
      blimp/<id>/operator/<name> only (so the key names the certificate that asked);
    - emulator: may put the emulator's truth;
    - any peer with a lab certificate: may put an e-stop;
    - groundstation (another station, flying `neighbours`: a fleet shard): may put the states of its blimps
      (blimp/<id>/fleet/state) and receives those of `blimps`;
    - router (link.topology: router): all of the above.
    """
    return endpoint_acl(link, GROUNDSTATION, blimps, neighbours)


def router_acl(link: LinkSettings, blimps: Sequence[str]) -> dict[str, Any]:
    """The router's ACL for the blimps it serves: each flow's sender may send it (ingress from the sender's
    certificate) and the receiver may get it (egress to the receiver's), for every flow of every blimp in
    `blimps`; nothing else crosses the router. A dashboard's command, another blimp's IMU, a blimp the router does
    not serve: dropped at the router, before any endpoint."""
    b = AclBuilder()
    for blimp_id in blimps:
        for f in flows(link, blimp_id):
            b.receive_from(f.sender, f)
            b.send_to(f.receiver, f)
    return b.acl()


def viewer_acl(link: LinkSettings, role: str, blimps: Sequence[str] = ()) -> dict[str, Any]:
    """The ACL of a viewer (`dashboard`, `operator-<name>`, the Foxglove view as `dashboard`) for `blimps`; empty:
    every blimp (the fleet dashboard), through the keys of blimp `*`.

    The telemetry is taken from the station only (through a router: from the router, which took it from the station
    only), the bridge's status from that bridge only (for named blimps: no certificate is called bridge-*); a viewer
    sends e-stops (any lab role may) and an operator its requests. Any other certificate at the station's address,
    putting telemetry, is dropped before the viewer sees it.
    """
    via_router = link.topology == "router"
    b = AclBuilder()
    for blimp_id in blimps or ["*"]:
        for f in flows(link, blimp_id):
            if "*" in f.sender or "*" in f.receiver:
                continue  # bridge-*: the fleet view's flows with a bridge have no subject
            if f.receiver == role:
                b.receive_from(f.sender, f)
                if via_router:
                    b.receive_from(ROUTER, f)
            elif f.sender in (role, ANY):
                b.send_to(f.receiver, f)
                if via_router:
                    b.send_to(ROUTER, f)
    return b.acl()


def emulator_acl(link: LinkSettings, blimps: Sequence[str]) -> dict[str, Any]:
    """The lab emulator's ACL: it sends each blimp's truth to the station and takes nothing from anyone."""
    return endpoint_acl(link, EMULATOR, blimps)
