"""``companion pki``: make a fleet's certificate authority and its processes' credentials.

``companion pki init --dir pki --fleet NAME`` makes the authority; ``companion pki issue ROLE
--dir pki [--fleet FLEET] [--host ADDRESS]`` one role's certificate and key (``vehicle-<id>``,
``mission``, ``tracker``, ``monitor``, ``replay``, ``router``) for one fleet (default: the
authority's name). Step by step: README, "Security".
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from . import pki
from .config import ConfigError
from .pki import PkiError, init_ca, issue

__all__ = ["add_arguments"]


def _days(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and 0 < value <= 3650):
        raise argparse.ArgumentTypeError(f"expected 0 < days <= 3650, got {text}")
    return value


def _init(args: argparse.Namespace) -> int:
    try:
        ca = init_ca(Path(args.dir), args.fleet, args.days, args.force)
    except PkiError as exc:
        raise ConfigError(str(exc)) from exc
    print(f"{ca}: authority of fleet {args.fleet!r}; keep {Path(args.dir) / 'ca.key'} off the "
          "vehicles. Next: companion pki issue ROLE --dir " + args.dir)
    return 0


def _issue(args: argparse.Namespace) -> int:
    try:
        creds = issue(Path(args.dir), args.role, args.days, tuple(args.host or ()),
                      fleet=args.fleet)
    except PkiError as exc:
        raise ConfigError(str(exc)) from exc
    print(f"{creds.certificate_pem}, {creds.private_key_pem}: {args.role} of fleet "
          f"{pki.fleet_of(creds.certificate_pem)!r}. In its fleet file: "
          f"[zenoh] tls_ca = \"{creds.ca_pem}\", tls_certificate = \"{creds.certificate_pem}\", "
          f"tls_private_key = \"{creds.private_key_pem}\"")
    return 0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="pki_command", required=True)
    init = sub.add_parser("init", help="make the fleet's certificate authority")
    init.add_argument("--dir", required=True, help="folder for ca.pem and ca.key")
    init.add_argument("--fleet", required=True, help="fleet name (written into every certificate)")
    init.add_argument("--days", type=_days, default=365.0, help="validity (default 365)")
    init.add_argument("--force", action="store_true", help="replace an existing authority")
    init.set_defaults(func=_init)
    iss = sub.add_parser("issue", help="issue one role's certificate and key")
    iss.add_argument("role", help="vehicle-<id>, mission, tracker, monitor, replay or router")
    iss.add_argument("--dir", required=True, help="the authority's folder (pki init --dir)")
    iss.add_argument("--days", type=_days, default=365.0, help="validity (default 365)")
    iss.add_argument("--fleet", help="the fleet whose keys it may publish (default: the "
                     "authority's name; an airspace's authority issues for each fleet in it)")
    iss.add_argument("--host", action="append", metavar="ADDRESS",
                     help="a name or IP others reach this process by, when it listens "
                          "(repeatable; localhost and 127.0.0.1 are always in)")
    iss.set_defaults(func=_issue)
