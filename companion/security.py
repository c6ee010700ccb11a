"""Securing a Zenoh session: mutual TLS on every link and access control by role.

What Zenoh itself enforces (the Python package runs the full Zenoh runtime, so its
``access_control`` and TLS link work as in zenohd; checked by the real-session tests in
``tests/security``):

- *who joins*: ``transport/link/protocols = ["tls"]`` and ``enable_mtls``: a process that cannot
  show a certificate of the fleet's authority (or shows an expired one) gets no link, so it
  can neither publish nor receive;
- *who publishes what*: every session (router and peers alike) applies the same ACL to what
  comes in on each link, matched by the common name of the certificate the link's far end
  showed (``cert_common_names``). ``vehicle-<id>`` may put only ``fleet/<f>/vehicles/<id>/*``
  and declare only the token ``fleet/<f>/alive/<id>``; ``mission`` only ``fleet/<f>/mission``;
  ``tracker`` only ``fleet/<f>/obstacles/*``; ``monitor`` nothing; ``replay`` anything under
  ``fleet/**`` except the secured fleet's own keys (it replays under another fleet name);
  ``router`` relays what its own ACL let in, so it is trusted with the fleet's keys.
  Every role may subscribe to (and receive) any ``fleet/**`` key. Anything else is denied.

In an airspace several fleets share (``airspace``: one authority, one router, the same ids in
each fleet) the peers of different fleets link directly, so every session's ACL admits any
fleet's roles: ``vehicle-<id>`` may put ``fleet/*/vehicles/<id>/*`` for every id up to
:data:`AIRSPACE_MAX_ID`, ``mission`` any fleet's go, ``tracker`` any fleet's tracks, and
``replay`` nothing. A certificate binds the role and the id, not the fleet: within one
airspace's authority, vehicle 3 still cannot speak as vehicle 1, but it can as vehicle 3 of
another fleet (the receivers' plausibility gate is what remains against that).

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
from .config import ConfigError, ZenohSettings
from .logs import event

__all__ = ["AIRSPACE_MAX_ID", "ROUTER_ROLE", "acl", "add_credential_arguments", "apply", "role_settings", "roles"]

log = logging.getLogger("companion.security")

ROUTER_ROLE = "router"
#: The vehicle ids a shared airspace's access control knows (a live flight's ids are <= 254:
#: vehicle i is MAVLink system i + 1). Zenoh matches certificate names exactly, one rule each.
AIRSPACE_MAX_ID = 254
#: Every message kind a subscriber needs to send, and a receiver to be sent.
_SUBSCRIBE = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
_DELIVER = ["put", "delete", "reply", "liveliness_token", *_SUBSCRIBE]
_PUBLISH = ["put", "liveliness_token"]


def roles(members: Iterable[int]) -> list[str]:
    """Every role of a fleet with these vehicle ids (the CNs its ACL knows)."""
    return [*(f"vehicle-{m}" for m in sorted(members)), "mission", "tracker", "monitor", "replay",
            ROUTER_ROLE]


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str],
          permission: str = "allow") -> dict[str, Any]:
    return {"id": rule_id, "permission": permission, "flows": [flow], "messages": messages,
            "key_exprs": key_exprs}


def acl(fleet: str, members: Iterable[int], airspace: bool = False) -> dict[str, Any]:
    """The ``access_control`` config of every session of fleet ``fleet`` (see the module doc);
    ``airspace``: of every fleet sharing the bus."""
    # no fleet named (a bare router, a monitor of every fleet): any fleet's vehicles, as airspace
    members = sorted(set(members) | set(range(AIRSPACE_MAX_ID + 1) if airspace or not fleet else ()))
    f = f"fleet/{'*' if airspace else fleet or '*'}"  # no fleet named (a bare router): any fleet
    not_here = "fleet/**" if airspace else f"{f}/**" if fleet else "not/a/fleet/key"
    rules = [_rule("deliver", "egress", _DELIVER, ["fleet/**"]),
             _rule("subscribe", "ingress", _SUBSCRIBE, ["fleet/**"]),
             _rule("relay", "ingress", ["put", "delete", "reply", "liveliness_token"], ["fleet/**"]),
             _rule("mission", "ingress", ["put"], [f"{f}/mission"]),
             _rule("tracker", "ingress", ["put"], [f"{f}/obstacles/*"]),
             _rule("replay", "ingress", _PUBLISH, ["fleet/**"]),
             _rule("replay-not-here", "ingress", _PUBLISH + ["delete", "reply"],
                   [not_here], "deny"),
             _rule("liveliness-replies", "ingress", ["reply"], [f"{f}/alive/*"])]
    subjects: list[dict[str, Any]] = [{"id": "everyone", "cert_common_names": roles(members)}]
    policies: list[dict[str, Any]] = [{"id": "everyone", "rules": ["deliver", "subscribe"],
                                       "subjects": ["everyone"]}]
    for role in ("mission", "tracker", ROUTER_ROLE, "replay"):
        subjects.append({"id": role, "cert_common_names": [role]})
        policies.append({"id": role, "rules": {"router": ["relay", "liveliness-replies"],
                                               "replay": ["replay", "replay-not-here"]}.get(role, [role]),
                         "subjects": [role]})
    if members:  # Zenoh refuses an empty list of names
        subjects.append({"id": "vehicles", "cert_common_names": [f"vehicle-{m}" for m in members]})
        policies.append({"id": "vehicles", "rules": ["liveliness-replies"], "subjects": ["vehicles"]})
    for m in members:
        rules.append(_rule(f"vehicle-{m}", "ingress", ["put"], [f"{f}/vehicles/{m}/*"]))
        rules.append(_rule(f"vehicle-{m}-alive", "ingress", ["liveliness_token"], [f"{f}/alive/{m}"]))
        subjects.append({"id": f"vehicle-{m}", "cert_common_names": [f"vehicle-{m}"]})
        policies.append({"id": f"vehicle-{m}", "rules": [f"vehicle-{m}", f"vehicle-{m}-alive"],
                         "subjects": [f"vehicle-{m}"]})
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
                             "admit every fleet's vehicle-<id> on its id's keys (README "
                             "\"Security\")")


def _existing(path: str, key: str) -> str:
    if not path:
        raise ConfigError(f"mutual TLS needs tls_ca, tls_certificate and tls_private_key "
                          f"- at `$.zenoh.{key}`")
    if not Path(path).is_file():
        raise ConfigError(f"{path}: no such file (make credentials with `companion pki init` and "
                          f"`companion pki issue ROLE`, see README \"Security\") - at `$.zenoh.{key}`")
    return str(Path(path).resolve())


def apply(config: zenoh.Config, settings: ZenohSettings, fleet: str,
          members: Iterable[int] | None) -> None:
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
    config.insert_json5("access_control", json.dumps(acl(fleet, members or [], settings.airspace)))
