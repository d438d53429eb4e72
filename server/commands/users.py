"""`stewart-console users`: issue, list and revoke the named operators' tokens of a data
directory (server/persistence/users.py). ``users add NAME --role ROLE --data DIR`` prints the new token once,
as the last word of its output; only its hash is stored. A running console sees the change at
its next request."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from ..persistence.users import ROLES, UserError, UserStore


def register(subparsers) -> None:
    p = subparsers.add_parser("users", help="named operators: add, list, revoke",
                              description="Named operators and their roles (observer, operator, engineer), "
                                          "kept hashed in <data>/users.json (mode 0600).")
    sub = p.add_subparsers(dest="users_command", required=True)
    add = sub.add_parser("add", help="issue a token for a new user (printed once)")
    add.add_argument("name", help="the user's name (letters, digits, '.', '_', '-'; at most 64)")
    add.add_argument("--role", required=True, help=f"one of {', '.join(ROLES)}")
    lst = sub.add_parser("list", help="the users, revoked ones included (no tokens)")
    rev = sub.add_parser("revoke", help="revoke a user's token (it stops working at once)")
    rev.add_argument("name")
    for q in (add, lst, rev):
        q.add_argument("--data", type=Path, default=Path("data"), metavar="DIR",
                       help="the console's data directory (default ./data)")
    p.set_defaults(func=run)


def _when(t) -> str:
    return time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime(t)) + "Z" if t else "-"


def run(args: argparse.Namespace) -> int:
    store = UserStore(args.data)
    try:
        if args.users_command == "add":
            token = store.add(args.name, args.role)
            print(f"user {args.name} ({args.role}) added in {store.path}; its token, shown only now: {token}")
        elif args.users_command == "revoke":
            user = store.revoke(args.name)
            print(f"user {user['name']} ({user['role']}) revoked: its token no longer works")
        else:
            users = store.list()
            if not users:
                print(f"no users in {store.path} (the console token is the only one, an engineer's)")
            for u in users:
                state = f"revoked {_when(u['revoked'])}" if u["revoked"] else "active"
                print(f"{u['name']}\t{u['role']}\tcreated {_when(u['created'])}\t{state}")
    except UserError as exc:
        print(f"stewart-console users {args.users_command}: {exc}", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        print(f"stewart-console users {args.users_command}: cannot use {store.path}: {exc}", file=sys.stderr)
        return 1
    return 0
