"""Users, passwords (scrypt) and bearer tokens.

Passwords are hashed with scrypt (RFC 7914, from the standard library) and a
random salt; tokens are random 32-byte strings of which only the SHA-256 is
stored, so a copied database holds no usable credential.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import secrets
import sqlite3
import threading
import time
from dataclasses import dataclass, field
from functools import cache

from . import store
from .db import IntegrityError, now

SCRYPT = {"n": 2**14, "r": 8, "p": 1, "dklen": 32}
ROLES = ("coach", "player")
MIN_PASSWORD = 10


def normalise_username(name: str) -> str:
    """One spelling per user: whitespace trimmed and collapsed, case folded
    (``" Admin"`` and ``admin`` are the same user)."""
    return " ".join(name.split()).casefold()


def password_problem(password: str) -> str | None:
    """Why a password is refused, or None."""
    if not password.strip():
        return "a password must not be blank"
    if len(password) < MIN_PASSWORD:
        return f"a password needs at least {MIN_PASSWORD} characters"
    return None


@cache
def _dummy_hash() -> str:
    """A stored hash to check unknown users' passwords against: the same work as a
    known user's (one scrypt), so the answer's timing does not tell them apart."""
    return hash_password(secrets.token_urlsafe(16))


@dataclass
class Backoff:
    """Failed logins per username and per address: after ``free`` failures within
    ``window_s`` each further attempt must wait twice as long as the last (from
    1 s, capped at ``cap_s``); a success clears the username's count.
    In memory, per API process."""

    free_per_user: int = 5
    free_per_address: int = 20
    window_s: float = 900.0
    cap_s: float = 900.0
    _fails: dict[str, list[float]] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def _wait(self, key: str, free: int, t: float) -> float:
        times = [x for x in self._fails.get(key, []) if t - x < self.window_s]
        self._fails[key] = times
        extra = len(times) - free
        if extra < 0:
            return 0.0
        delay = min(self.cap_s, 2.0 ** extra)
        return max(0.0, times[-1] + delay - t)

    def retry_after(self, username: str, address: str) -> float:
        """Seconds to wait before this attempt may be checked (0: go ahead)."""
        t = time.monotonic()
        with self._lock:
            return max(self._wait("u:" + username, self.free_per_user, t),
                       self._wait("a:" + address, self.free_per_address, t))

    def failed(self, username: str, address: str) -> None:
        t = time.monotonic()
        with self._lock:
            for key in ("u:" + username, "a:" + address):
                self._fails.setdefault(key, []).append(t)

    def succeeded(self, username: str) -> None:
        with self._lock:
            self._fails.pop("u:" + username, None)


def retry_after_header(seconds: float) -> str:
    return str(max(1, math.ceil(seconds)))


@dataclass(frozen=True)
class User:
    id: int
    username: str
    role: str
    player_id: int | None

    @property
    def is_coach(self) -> bool:
        return self.role == "coach"


def hash_password(password: str) -> str:
    salt = secrets.token_bytes(16)
    dk = hashlib.scrypt(password.encode(), salt=salt, maxmem=2**26, **SCRYPT)
    return f"scrypt${SCRYPT['n']}${SCRYPT['r']}${SCRYPT['p']}${salt.hex()}${dk.hex()}"


def verify_password(password: str, stored: str) -> bool:
    try:
        algo, n, r, p, salt, dk = stored.split("$")
    except ValueError:
        return False
    if algo != "scrypt":
        return False
    got = hashlib.scrypt(password.encode(), salt=bytes.fromhex(salt), n=int(n), r=int(r),
                         p=int(p), dklen=len(bytes.fromhex(dk)), maxmem=2**26)
    return hmac.compare_digest(got, bytes.fromhex(dk))


def token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def create_user(conn: sqlite3.Connection, username: str, password: str, role: str,
                player_id: int | None = None) -> User:
    if role not in ROLES:
        raise ValueError(f"role must be coach or player, got {role!r}")
    problem = password_problem(password)
    if problem:
        raise ValueError(problem)
    username = normalise_username(username)
    if not username:
        raise ValueError("a username must not be blank")
    uid = store.insert_user(conn, username, role, hash_password(password), player_id)
    return User(uid, username, role, player_id)


def ensure_admin(conn: sqlite3.Connection, password: str | None) -> str | None:
    """Create the first admin (a coach named ``admin``) when there are no users.

    Returns the generated password to print once, or None when a password was
    given or users already exist.
    """
    if store.any_user(conn):
        return None
    generated = None
    if not password:
        generated = password = secrets.token_urlsafe(12)
    try:
        create_user(conn, "admin", password, "coach")
    except IntegrityError:  # another process created it at the same moment
        return None
    return generated


def login(conn: sqlite3.Connection, username: str, password: str, hours: float) -> str | None:
    row = store.user_credentials(conn, normalise_username(username))
    if row is None:
        verify_password(password, _dummy_hash())
        return None
    if not verify_password(password, row["password_hash"]):
        return None
    token = secrets.token_urlsafe(32)
    store.add_token(conn, token_hash(token), int(row["id"]), now() + hours * 3600)
    return token


def user_for_token(conn: sqlite3.Connection, token: str) -> User | None:
    row = store.user_by_token(conn, token_hash(token))
    if row is None:
        return None
    return User(row["id"], row["username"], row["role"], row["player_id"])


def logout(conn: sqlite3.Connection, token: str) -> None:
    store.delete_token_hash(conn, token_hash(token))


def list_tokens(conn: sqlite3.Connection) -> list[dict[str, object]]:
    """The live login tokens (never the tokens themselves): id, user, expiry."""
    return store.live_tokens(conn)


def revoke_token(conn: sqlite3.Connection, token_id: int) -> bool:
    return store.delete_token(conn, token_id)
