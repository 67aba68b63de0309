"""The access token: who may use an app that is reachable beyond loopback (Jupyter-style).

``gta app --host H`` with a non-loopback H requires a token: ``--token T``, else the
``GTA_APP_TOKEN`` environment variable, else a random 32-byte one printed in the serving line.
``--no-token`` turns the gate off, with a loud warning. On loopback there is no token, as before.

Until a client gives the token it sees only a text field "Access token" and a button "Enter":
no scene, no panel, no upload, no compute (:class:`app.web.server.ClientSession` builds nothing
else before :meth:`AccessGate.attempt` accepts). Tokens are compared in constant time
(:func:`hmac.compare_digest`); after :data:`FREE_TRIES` wrong attempts from one client (its network
address), it gets at most one try every :data:`SLOW_INTERVAL_S`. Attempts are logged, never the token.

viser 1.1 drops the page's query string before its websocket connects, so the server cannot read
``?token=T`` from the URL: the prompt is the way in.
"""

from __future__ import annotations

import hmac
import ipaddress
import logging
import secrets
import sys
import threading
import time
from collections.abc import Callable, Hashable, Mapping
from dataclasses import dataclass
from typing import Any

from gta_core.errors import GTAError

log = logging.getLogger("gta.app")

#: Wrong attempts a client may make at full speed.
FREE_TRIES = 5
#: After those, the shortest time between two attempts of one client, seconds.
SLOW_INTERVAL_S = 2.0
#: Environment variable that carries the token.
TOKEN_ENV = "GTA_APP_TOKEN"


def is_loopback(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) only accepts connections from this machine."""
    if host.strip().lower() in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class TokenChoice:
    """The token a server uses (None: no gate) and where it came from (``--token``, env, random, ...)."""

    token: str | None
    source: str


def choose_token(host: str, token: str | None, no_token: bool, env: Mapping[str, str]) -> TokenChoice:
    """The access token for serving on ``host`` (see the module docstring).

    Raises:
        GTAError: ``--token`` together with ``--no-token``, or an empty or too short token.
    """
    if no_token and token:
        raise GTAError("--token and --no-token contradict each other: give one")
    if no_token:
        return TokenChoice(None, "--no-token")
    given, source = (token, "--token") if token else (env.get(TOKEN_ENV) or None, TOKEN_ENV)
    if given is not None:
        if len(given.strip()) < 8:
            raise GTAError(f"{source}: an access token needs at least 8 characters")
        return TokenChoice(given.strip(), source)
    if is_loopback(host):
        return TokenChoice(None, "loopback")
    return TokenChoice(secrets.token_hex(32), "random")


def warn_no_token(host: str, out: Callable[[str], object] = sys.stderr.write) -> None:
    """The loud warning for ``--no-token`` beyond loopback."""
    if is_loopback(host):
        return
    bar = "!" * 78
    out(
        f"{bar}\nWARNING: --no-token on {host}: ANYONE who can reach this port can see every scene, upload files\n"
        "into the workspace and start jobs on this machine. Prefer an SSH tunnel:\n"
        "    ssh -L 8080:localhost:8080 <this-machine>   (and serve on 127.0.0.1)\n"
        f"{bar}\n"
    )


@dataclass
class _Tries:
    wrong: int = 0
    last: float = -1e18


@dataclass(frozen=True)
class Attempt:
    """The answer to one attempt: accepted, or refused (wrong, or too soon: ``wait_s`` > 0)."""

    ok: bool
    wait_s: float = 0.0
    message: str = ""


class AccessGate:
    """Checks tokens (constant time) and slows down a client's wrong attempts.

    Args:
        token: the server's token; None means no gate (every client is let in).
        free_tries: wrong attempts allowed at full speed, per client.
        interval_s: after those, the shortest time between two attempts of that client.
        clock: monotonic seconds (tests pass a fake one).
    """

    def __init__(
        self,
        token: str | None,
        free_tries: int = FREE_TRIES,
        interval_s: float = SLOW_INTERVAL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._token = token.encode("utf-8") if token is not None else None
        self.free_tries = free_tries
        self.interval_s = interval_s
        self._clock = clock
        self._tries: dict[Hashable, _Tries] = {}
        self._lock = threading.Lock()

    @property
    def required(self) -> bool:
        return self._token is not None

    def attempt(self, who: Hashable, given: str) -> Attempt:
        """Check ``given`` for client ``who`` (its network address); logs the attempt, never the token."""
        if self._token is None:
            return Attempt(True)
        now = self._clock()
        with self._lock:
            t = self._tries.setdefault(who, _Tries())
            if t.wrong >= self.free_tries and now - t.last < self.interval_s:
                wait = self.interval_s - (now - t.last)
                log.warning("access: %s tried again too soon (%d wrong so far); refused unchecked", who, t.wrong)
                return Attempt(False, wait, f"Too many wrong tokens: wait {wait:.1f} s and try again.")
            t.last = now
            ok = hmac.compare_digest(given.strip().encode("utf-8"), self._token)
            if ok:
                self._tries.pop(who, None)
            else:
                t.wrong += 1
            wrong = t.wrong
        if ok:
            log.info("access: %s gave the right token", who)
            return Attempt(True)
        log.warning("access: %s gave a wrong token (%d wrong so far)", who, wrong)
        slow = wrong >= self.free_tries
        return Attempt(
            False,
            self.interval_s if slow else 0.0,
            "Wrong token." + (f" From now on, one try every {self.interval_s:g} s." if slow else ""),
        )


def client_address(server: object, client_id: int) -> str:
    """The network address (IP) of viser client ``client_id``, or ``client <id>`` where viser hides it."""
    try:
        conn = server._websock_server._live_connections[client_id]  # type: ignore[attr-defined]
        addr = conn.remote_address
        return str(addr[0]) if isinstance(addr, (tuple, list)) else str(addr)
    except (AttributeError, KeyError, IndexError, TypeError):
        return f"client {client_id}"


class AccessPrompt:
    """What a client sees until it gives the token: a text field "Access token" and a button "Enter".

    Args:
        client: the viser client (only its GUI is used: nothing goes to its scene).
        gate: the server's :class:`AccessGate`.
        who: the client's network address (the key of its attempts).
        on_pass: called once, on the handler thread, when the token was right (it opens the app).
    """

    def __init__(self, client: Any, gate: AccessGate, who: str, on_pass: Callable[[], None]) -> None:
        gui = client.gui
        self._gate, self._who, self._on_pass = gate, who, on_pass
        self._lock = threading.Lock()
        self.passed = False
        self.intro = gui.add_markdown(
            "**GTA Studio** is protected by an access token. It was printed where the server started "
            "(`GTA Studio serving on ... (access token: ...)`)."
        )
        self.field = gui.add_text("Access token", "")
        self.button = gui.add_button("Enter")
        self.note = gui.add_markdown("")
        self.button.on_click(lambda _event: self.submit(str(self.field.value)))

    def submit(self, given: str) -> bool:
        """Try ``given``; on success remove the prompt and open the app. Returns whether it was accepted."""
        with self._lock:
            if self.passed:
                return True
            res = self._gate.attempt(self._who, given)
            if not res.ok:
                self.note.content = f"**{res.message}**"
                return False
            self.passed = True
        for handle in (self.intro, self.field, self.button, self.note):
            try:
                handle.remove()
            except Exception:  # noqa: BLE001 - the client may be gone
                pass
        try:
            self._on_pass()
        except Exception:  # noqa: BLE001 - one broken client must not stop the server
            log.exception("%s: opening the app failed", self._who)
        return True
