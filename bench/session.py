"""How a benchmark's client logs in: NoSecurity and anonymous, or SignAndEncrypt with a user.

A secure login is a provisioned client identity (:func:`runtime.cli.provision.provision_node`: its
PKI folder holds its own certificate and trusts the gateway's) and a user with a password. A
benchmark's child process takes the same as options (:func:`add_arguments`): ``--client-pki DIR``,
``--app-uri``, ``--policy``, ``--user`` and ``--password-file`` (the password is the file's first
line; a file, so that it never shows in a process list).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from asyncua import Client

from edge.security.pki import Pki
from runtime.cli.provision import ClientIdentity

DEFAULT_POLICY = "Basic256Sha256"


@dataclass(frozen=True)
class Login:
    """Who a client is; ``identity`` None is a NoSecurity, anonymous session."""

    identity: ClientIdentity | None = None
    user: str | None = None
    password: str | None = None
    policy: str = DEFAULT_POLICY

    @property
    def secure(self) -> bool:
        return self.identity is not None

    def describe(self) -> str:
        if self.identity is None:
            return "NoSecurity, anonymous"
        return f"SignAndEncrypt {self.policy}, user {self.user}"

    async def client(self, url: str, timeout_s: float, watchdog_s: float = 1.0) -> Client:
        """A client for ``url``, not connected (a secure one asks the server for its endpoints).

        ``watchdog_s``: how often, and how patiently, the client asks the server whether it is
        alive (asyncua's default 1 s: a server that does not answer within it is taken for lost).
        """
        client = Client(url, timeout=timeout_s, watchdog_intervall=watchdog_s)
        if self.user is not None:
            client.set_user(self.user)
            client.set_password(self.password or "")
        if self.identity is not None:
            await self.identity.secure(client, self.policy)
        return client

    def argv(self, password_file: Path) -> list[str]:
        """The options that say the same to a child process (the password written to ``password_file``)."""
        if self.identity is None:
            return []
        out = ["--client-pki", str(self.identity.pki.root), "--app-uri", self.identity.app_uri]
        out += ["--policy", self.policy]
        if self.user is not None:
            password_file.touch(mode=0o600)
            password_file.write_text((self.password or "") + "\n")
            out += ["--user", self.user, "--password-file", str(password_file)]
        return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("secure session (default: NoSecurity, anonymous)")
    g.add_argument(
        "--client-pki", type=Path, help="the client's PKI folder: SignAndEncrypt with its certificate"
    )
    g.add_argument(
        "--app-uri", help="the client's application URI (default: urn:softdcs:client:<folder name>)"
    )
    g.add_argument(
        "--policy", default=DEFAULT_POLICY, help=f"SignAndEncrypt policy (default {DEFAULT_POLICY})"
    )
    g.add_argument("--user", help="user name")
    g.add_argument("--password-file", type=Path, help="the user's password: the file's first line")


def from_args(a: argparse.Namespace) -> Login:
    identity = None
    if a.client_pki is not None:
        identity = ClientIdentity(Pki(a.client_pki), a.app_uri or f"urn:softdcs:client:{a.client_pki.name}")
    password = None
    if a.password_file is not None:
        password = a.password_file.read_text().splitlines()[0] if a.password_file.stat().st_size else ""
    return Login(identity, a.user, password, a.policy)
