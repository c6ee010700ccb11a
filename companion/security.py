"""Securing a Zenoh session: mutual TLS on every link and access control by role.

What Zenoh itself enforces (the Python package runs the full Zenoh runtime, so its
``access_control`` and TLS link work as in zenohd; checked by the real-session tests in
``tests/security``):

- *who joins*: ``transport/link/protocols = ["tls"]`` and ``enable_mtls``: a process that cannot
  show a certificate of the fleet's authority (or shows an expired one) gets no link, so it
  can neither publish nor receive;
- *who publishes what*: every session (router and peers alike) applies the same ACL to what
  comes in on each link, matched by the common name of the certificate the link's far end
  showed (``cert_common_names``, ``<role>@<fleet>``: :mod:`companion.pki`). ``vehicle-<id>@<f>``
  may put only ``fleet/<f>/vehicles/<id>/*`` and the ADS-B traffic its PX4 hears,
  ``fleet/<f>/obstacles/adsb-*``, and declare only the token ``fleet/<f>/alive/<id>``;
  ``mission@<f>`` only ``fleet/<f>/mission`` and ``fleet/<f>/command`` (so only it may command
  the fleet; a vehicle's answer goes on its own ``vehicles/<id>/ack``); ``tracker@<f>`` only ``fleet/<f>/obstacles/*``;
  ``monitor@<f>`` nothing; ``replay@<f>`` only under ``fleet/replay-*/`` (a fleet name no live
  fleet may admit, so a replay is seen by monitors, never avoided by companions);
  ``router@<f>`` (the fleet's router, or the authority's: an airspace's) relays what its own
  ACL let in, so it is trusted with every key. Every role may subscribe to (and receive) any
  ``fleet/**`` key. Anything else is denied. So the key's fleet is checked against the
  certificate's in the ACL, on every receiving session, before any payload is decoded: the
  one place that knows which certificate a sample came over.

In an airspace several fleets share (``airspace``: one authority, one router) the peers of
different fleets link directly, so every session's ACL names the fleets it admits (its own and
``[fleet] admit``): their roles, each bound to its own fleet's keys, for every vehicle id up to
:data:`AIRSPACE_MAX_ID` (Zenoh matches names exactly: one rule per fleet and id). A fleet not
admitted cannot publish to this session at all, and the companion does not subscribe to it.

What it cannot do: a subscriber in Python is not told which certificate a sample came over, so
"the id in the payload is the certificate's" is enforced in two steps: the ACL binds the key to
the certificate, and receivers refuse a payload whose id differs from its key's
(:mod:`companion.daemon`, the monitor).
"""

from __future__ import annotations

import argparse
import json
import logging
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import zenoh

from . import pki
from .config import REPLAY_PREFIX, ConfigError, ZenohSettings
from .logs import event
from .pki import common_name

__all__ = ["AIRSPACE_MAX_ID", "REPLAY_PREFIX", "ROUTER_ROLE", "acl", "add_credential_arguments",
           "apply", "is_replay_name", "role_settings", "roles"]

log = logging.getLogger("companion.security")

ROUTER_ROLE = "router"
#: The vehicle ids a shared airspace's access control knows (a live flight's ids are <= 254:
#: vehicle i is MAVLink system i + 1). Zenoh matches certificate names exactly, one rule each.
AIRSPACE_MAX_ID = 254
#: A replay publishes only under a fleet name with this prefix, which no live fleet admits
#: (:func:`companion.config.check` refuses it in ``[fleet] name`` and ``admit``).
REPLAY_KEYS = f"fleet/{REPLAY_PREFIX}$*/**"
#: The obstacle ids a vehicle may publish: the ADS-B traffic its PX4 hears
#: (:func:`companion.adsb.obstacle_id`), never a tracker's tracks.
ADSB_KEYS = "adsb-$*"
#: Every message kind a subscriber needs to send, and a receiver to be sent.
_SUBSCRIBE = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
_DELIVER = ["put", "delete", "reply", "liveliness_token", *_SUBSCRIBE]
_PUBLISH = ["put", "liveliness_token"]


def roles(members: Iterable[int]) -> list[str]:
    """Every role of a fleet with these vehicle ids (its certificates' CNs, before ``@fleet``)."""
    return [*(f"vehicle-{m}" for m in sorted(members)), "mission", "tracker", "monitor", "replay",
            ROUTER_ROLE]


def is_replay_name(fleet: str) -> bool:
    """Whether ``fleet`` is a replay's name (``replay-...``): no live fleet may admit one."""
    return fleet.startswith(REPLAY_PREFIX)


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str],
          permission: str = "allow") -> dict[str, Any]:
    return {"id": rule_id, "permission": permission, "flows": [flow], "messages": messages,
            "key_exprs": key_exprs}


def acl(fleet: str, members: Iterable[int], airspace: bool = False, admit: Iterable[str] = (),
        authority: str = "") -> dict[str, Any]:
    """The ``access_control`` config of every session of fleet ``fleet`` (see the module doc).

    ``airspace``: the bus is shared with the fleets in ``admit``, each of whose roles may
    publish its own fleet's keys (vehicle ids 0..:data:`AIRSPACE_MAX_ID`); without it only
    ``fleet``'s roles publish. ``authority``: the name the certificate authority was made with,
    whose ``router`` is trusted to relay (an airspace's router); ``fleet`` "" (a bare router):
    the fleets in ``admit`` only."""
    own = sorted(set(members))
    fleets = list(dict.fromkeys(f for f in (fleet, *(admit if airspace or not fleet else ()))
                                if f))
    ids = {f: own if f == fleet and own else list(range(AIRSPACE_MAX_ID + 1)) for f in fleets}
    routers = [common_name(ROUTER_ROLE, f) for f in dict.fromkeys((fleet, authority)) if f]
    rules = [_rule("deliver", "egress", _DELIVER, ["fleet/**"]),
             _rule("subscribe", "ingress", _SUBSCRIBE, ["fleet/**"]),
             _rule("relay", "ingress", ["put", "delete", "reply", "liveliness_token"], ["fleet/**"]),
             _rule("replay", "ingress", _PUBLISH, [REPLAY_KEYS])]
    everyone = [*routers, *(common_name(r, f) for f in fleets for r in roles(ids[f]))]
    subjects: list[dict[str, Any]] = [{"id": "everyone", "cert_common_names": everyone},
                                      {"id": ROUTER_ROLE, "cert_common_names": routers}]
    policies: list[dict[str, Any]] = [{"id": "everyone", "rules": ["deliver", "subscribe"],
                                       "subjects": ["everyone"]}]
    if fleets:  # Zenoh refuses an empty list of names
        rules.append(_rule("liveliness-replies", "ingress", ["reply"],
                           [f"fleet/{f}/alive/*" for f in fleets]))
        subjects.append({"id": "replay", "cert_common_names": [common_name("replay", f)
                                                               for f in fleets]})
        policies.append({"id": "replay", "rules": ["replay"], "subjects": ["replay"]})
    policies.append({"id": ROUTER_ROLE, "rules": ["relay", *(["liveliness-replies"] if fleets
                                                              else [])],
                     "subjects": [ROUTER_ROLE]})
    for f in fleets:
        for role, keys in (("mission", [f"fleet/{f}/mission", f"fleet/{f}/command"]),
                           ("tracker", [f"fleet/{f}/obstacles/*"])):
            name = common_name(role, f)
            rules.append(_rule(name, "ingress", ["put"], keys))
            subjects.append({"id": name, "cert_common_names": [name]})
            policies.append({"id": name, "rules": [name], "subjects": [name]})
        vehicles = [common_name(f"vehicle-{m}", f) for m in ids[f]]
        subjects.append({"id": f"vehicles@{f}", "cert_common_names": vehicles})
        policies.append({"id": f"vehicles@{f}", "rules": ["liveliness-replies"],
                         "subjects": [f"vehicles@{f}"]})
        for m, name in zip(ids[f], vehicles):
            rules.append(_rule(name, "ingress", ["put"], [f"fleet/{f}/vehicles/{m}/*",
                                                          f"fleet/{f}/obstacles/{ADSB_KEYS}"]))
            rules.append(_rule(f"{name}-alive", "ingress", ["liveliness_token"],
                               [f"fleet/{f}/alive/{m}"]))
            subjects.append({"id": name, "cert_common_names": [name]})
            policies.append({"id": name, "rules": [name, f"{name}-alive"], "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def role_settings(credentials: Path | None, role: str, **fields: Any) -> ZenohSettings:
    """Settings of a process that speaks as ``role`` with the credentials in ``credentials``
    (a `companion pki` folder: ``ca.pem``, ``<role>.pem``, ``<role>.key``); None: insecure."""
    if credentials is None:
        return ZenohSettings(insecure=True, **fields)
    c = pki.credentials(credentials, role)
    return ZenohSettings(tls_ca=str(c.ca_pem), tls_certificate=str(c.certificate_pem),
                         tls_private_key=str(c.private_key_pem), **fields)


def add_credential_arguments(parser: argparse.ArgumentParser) -> None:
    """``--credentials DIR`` or ``--insecure``: one of them is required (secure by default);
    ``--airspace``: the bus is shared with other fleets of the same authority."""
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--credentials", type=Path, metavar="DIR",
                       help="a `companion pki` folder: ca.pem and this process's role's "
                            "certificate and key (README \"Security\")")
    group.add_argument("--insecure", action="store_true",
                       help="plain TCP without credentials or access control (warned)")
    parser.add_argument("--airspace", action="store_true",
                        help="the bus is an airspace shared by several fleets of one authority: "
                             "let in the --admit fleets' roles, each on its own fleet's keys "
                             "(README \"Security\")")
    parser.add_argument("--admit", action="append", default=[], metavar="FLEET",
                        help="another fleet of the airspace to hear (repeatable); any other "
                             "fleet's traffic is refused")


def _existing(path: str, key: str) -> str:
    if not path:
        raise ConfigError(f"mutual TLS needs tls_ca, tls_certificate and tls_private_key "
                          f"- at `$.zenoh.{key}`")
    if not Path(path).is_file():
        raise ConfigError(f"{path}: no such file (make credentials with `companion pki init` and "
                          f"`companion pki issue ROLE`, see README \"Security\") - at `$.zenoh.{key}`")
    return str(Path(path).resolve())


def apply(config: zenoh.Config, settings: ZenohSettings, fleet: str,
          members: Iterable[int] | None, admit: Iterable[str] = ()) -> None:
    """Mutual TLS and the fleet's ACL on ``config`` (or, with ``insecure``, a warning)."""
    if not (settings.insecure or settings.tls_ca or settings.tls_certificate
            or settings.tls_private_key):
        raise ConfigError("the bus has no credentials: give tls_ca, tls_certificate and "
                          "tls_private_key (`companion pki`, README \"Security\") or say "
                          "insecure = true - at `$.zenoh`")
    if settings.insecure:
        event(log, "insecure_bus", logging.WARNING, fleet=fleet,
              why="[zenoh] insecure = true: no authentication, no access control; anyone on "
                  "the network can join, listen and publish as any vehicle")
        return
    tls = {"root_ca_certificate": _existing(settings.tls_ca, "tls_ca"),
           "enable_mtls": True, "verify_name_on_connect": True, "close_link_on_expiration": True}
    certificate = _existing(settings.tls_certificate, "tls_certificate")
    private_key = _existing(settings.tls_private_key, "tls_private_key")
    for side in ("listen", "connect"):
        tls[f"{side}_certificate"] = certificate
        tls[f"{side}_private_key"] = private_key
    config.insert_json5("transport/link/tls", json.dumps(tls))
    config.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    authority = pki.authority_of(Path(tls["root_ca_certificate"]))
    config.insert_json5("access_control", json.dumps(acl(
        fleet, members or [], settings.airspace, admit, authority)))
