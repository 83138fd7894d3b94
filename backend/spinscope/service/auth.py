"""Users, passwords (scrypt) and bearer tokens.

Passwords are hashed with scrypt (RFC 7914, from the standard library) and a
random salt; tokens are random 32-byte strings of which only the SHA-256 is
stored, so a copied database holds no usable credential.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import sqlite3
from dataclasses import dataclass

from .db import now, transaction

SCRYPT = {"n": 2**14, "r": 8, "p": 1, "dklen": 32}
ROLES = ("coach", "player")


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


def _token_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


def create_user(conn: sqlite3.Connection, username: str, password: str, role: str,
                player_id: int | None = None) -> User:
    if role not in ROLES:
        raise ValueError(f"role must be coach or player, got {role!r}")
    if len(password) < 8:
        raise ValueError("password must be at least 8 characters")
    with transaction(conn):
        cur = conn.execute(
            "INSERT INTO users (username, role, password_hash, player_id, created_at) "
            "VALUES (?, ?, ?, ?, ?)", (username, role, hash_password(password), player_id, now()))
    return User(int(cur.lastrowid or 0), username, role, player_id)


def ensure_admin(conn: sqlite3.Connection, password: str | None) -> str | None:
    """Create the first admin (a coach named ``admin``) when there are no users.

    Returns the generated password to print once, or None when a password was
    given or users already exist.
    """
    if conn.execute("SELECT 1 FROM users LIMIT 1").fetchone():
        return None
    generated = None
    if not password:
        generated = password = secrets.token_urlsafe(12)
    try:
        create_user(conn, "admin", password, "coach")
    except sqlite3.IntegrityError:  # another process created it at the same moment
        return None
    return generated


def login(conn: sqlite3.Connection, username: str, password: str, hours: float) -> str | None:
    row = conn.execute("SELECT id, password_hash FROM users WHERE username = ?",
                       (username,)).fetchone()
    if row is None:
        verify_password(password, hash_password("timing-equaliser"))
        return None
    if not verify_password(password, row["password_hash"]):
        return None
    token = secrets.token_urlsafe(32)
    with transaction(conn):
        conn.execute("DELETE FROM tokens WHERE expires_at < ?", (now(),))
        conn.execute("INSERT INTO tokens (token_hash, user_id, expires_at) VALUES (?, ?, ?)",
                     (_token_hash(token), row["id"], now() + hours * 3600))
    return token


def user_for_token(conn: sqlite3.Connection, token: str) -> User | None:
    row = conn.execute(
        "SELECT u.id, u.username, u.role, u.player_id FROM tokens t JOIN users u "
        "ON u.id = t.user_id WHERE t.token_hash = ? AND t.expires_at > ?",
        (_token_hash(token), now())).fetchone()
    if row is None:
        return None
    return User(row["id"], row["username"], row["role"], row["player_id"])


def logout(conn: sqlite3.Connection, token: str) -> None:
    with transaction(conn):
        conn.execute("DELETE FROM tokens WHERE token_hash = ?", (_token_hash(token),))
