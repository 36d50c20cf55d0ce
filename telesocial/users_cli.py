"""`telesocial users`: the stack's users and roles, and the router config made from them.

    telesocial users list                     who may connect, and as what
    telesocial users roles                    what each role may do (from the topic table)
    telesocial users add ana --role visitor   a new user; prints its password once
    telesocial users rotate operator          a new password for a user; prints it once
    telesocial users remove ana
    telesocial users router-config --listen tls/0.0.0.0:7447 --paths-as /secrets
                                              the compose router's config file
    telesocial users export --for compute --out DIR
                                              only what one host needs (HOSTS in
                                              telesocial/secrets.py): its users and
                                              the CA's certificate, never the CA's key

The router reads users and rules when it starts: restart `telesocial up` (or
the router container) after a change.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from schemas.topics import default_robot
from telesocial.access import ROLES, describe_roles
from telesocial.router_config import router_settings
from telesocial.secrets import HOSTS, Secrets, write_file

RESTART = "restart the router (`telesocial up`, or the router container) for it to take effect"


def add_users_args(parser: argparse.ArgumentParser) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--secrets",
        type=Path,
        default=None,
        metavar="DIR",
        help="the secrets directory (default $TELESOCIAL_SECRETS or ./.secrets)",
    )
    sub = parser.add_subparsers(dest="users_command", required=True, metavar="ACTION")
    real_add_parser = sub.add_parser

    def add_parser(name: str, **kwargs: object) -> argparse.ArgumentParser:
        return real_add_parser(name, parents=[common], **kwargs)  # type: ignore[arg-type]

    sub.add_parser = add_parser  # type: ignore[method-assign]
    sub.add_parser("list", help="users and their roles")
    sub.add_parser("roles", help="what each role may do")
    sub.add_parser("init", help="make one user per role if there are none")
    add = sub.add_parser("add", help="add a user; prints its password once")
    add.add_argument("name")
    add.add_argument("--role", required=True, choices=ROLES)
    rotate = sub.add_parser("rotate", help="a new password for a user; prints it once")
    rotate.add_argument("name")
    remove = sub.add_parser("remove", help="remove a user")
    remove.add_argument("name")
    config = sub.add_parser("router-config", help="write the router's config (compose router)")
    config.add_argument("--listen", action="append", default=None, metavar="ENDPOINT")
    config.add_argument("--robot", default=default_robot())
    config.add_argument(
        "--paths-as",
        type=Path,
        default=None,
        metavar="DIR",
        help="where the secrets directory is mounted for the router (default: its path here)",
    )
    config.add_argument("--tls-name", action="append", default=[], metavar="HOST")
    config.add_argument("--out", type=Path, default=None, help="default DIR/router/router.json5")
    export = sub.add_parser(
        "export", help="a secrets directory for another host: only the users it runs"
    )
    export.add_argument(
        "--for",
        dest="host",
        required=True,
        metavar="HOST-ROLE",
        help=f"what the host runs: {', '.join(HOSTS)}",
    )
    export.add_argument("--out", type=Path, required=True, metavar="DIR", help="a new directory")
    export.add_argument(
        "--force", action="store_true", help="write into DIR even if it holds files"
    )


def users_main(ns: argparse.Namespace) -> int:
    store = Secrets(ns.secrets)
    action = ns.users_command
    if action == "list":
        users = store.users()
        for user in sorted(users.values(), key=lambda u: (ROLES.index(u.role), u.name)):
            print(f"{user.name:<16} {user.role}")
        print(f"({len(users)} users in {store.users_file})")
    elif action == "roles":
        for role, lines in describe_roles():
            print(role)
            for line in lines:
                print(f"  {line}")
    elif action == "init":
        made = store.ensure()
        print(f"{'made' if made else 'kept'} {store.users_file}")
    elif action == "add":
        store.ensure()  # the services' own users first, or `up` would find none
        user = store.add(ns.name, ns.role)
        print(f"added {user.name} ({user.role}); password: {user.password}")
        print(RESTART, file=sys.stderr)
    elif action == "rotate":
        user = store.rotate(ns.name)
        print(f"{user.name} ({user.role}): new password: {user.password}")
        print(RESTART, file=sys.stderr)
    elif action == "remove":
        store.remove(ns.name)
        print(f"removed {ns.name}")
        print(RESTART, file=sys.stderr)
    elif action == "router-config":
        listen = ns.listen or ["tls/0.0.0.0:7447"]
        settings = router_settings(
            listen, ns.robot, store, tls_names=ns.tls_name, paths_as=ns.paths_as
        )
        out = ns.out or store.dir / "router" / "router.json5"
        write_file(out, (json.dumps(settings, indent=2) + "\n").encode(), 0o600)
        print(f"wrote {out} (listen {', '.join(listen)}, robot {ns.robot})")
    elif action == "export":
        export(store, ns.host, ns.out, ns.force)
    return 0


def export(store: Secrets, host: str, out: Path, force: bool) -> None:
    """`users export`: write the host's part and say what is in it (no password)."""
    lines = store.export(host, out, force=force)
    print(f"wrote {out} for a {host} host (0700, files 0600):")
    for line in lines:
        print(f"  {line}")
    print(f"copy it there (`scp -rp {out} HOST:DIR`), then: {HOSTS[host].runs}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="telesocial users", description=__doc__.splitlines()[0])
    add_users_args(parser)
    return users_main(parser.parse_args(argv))
