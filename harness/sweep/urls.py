"""Storage URLs and their passwords: shown masked (`mask_url`, `url_to_save`, `scrub`), opened without a masked
password (`url_to_open`: the driver then takes it from ``PGPASSWORD`` or ``~/.pgpass``), and compared by server
(`same_server`), so a stored URL never carries a password to a server the user did not name."""

from __future__ import annotations

import re
from typing import Any


def mask_url(url: str | None) -> str:
    """``url`` with its password (if any) replaced by ``***``, as SQLAlchemy renders it with ``hide_password``."""
    if url is None:
        return "journal file"
    try:
        import sqlalchemy

        parsed = sqlalchemy.engine.make_url(url)
    except Exception:  # not a URL SQLAlchemy parses: mask a "user:password@" part by hand
        return re.sub(r"(://[^/:@]*:)[^@/]*@", r"\1***@", url)
    return parsed.render_as_string(hide_password=True) if parsed.password is not None else url


def _password(url: str | None) -> str | None:
    if url is None:
        return None
    try:
        import sqlalchemy

        password = sqlalchemy.engine.make_url(url).password
    except Exception:
        found = re.search(r"://[^/:@]*:([^@/]*)@", url)
        password = found.group(1) if found else None
    return None if password in (None, "", "***") else str(password)


def url_to_save(url: str | None) -> str | None:
    """The form of ``url`` written into ``sweep.json``: the password masked, never stored."""
    return None if url is None else mask_url(url)


#: What `mask_url` writes in place of a password.
MASK = "***"


def _without_password(url: Any) -> str:
    """The SQLAlchemy URL ``url`` rendered without any password (``user@host``, not ``user:***@host``).

    Built afresh with ``URL.create``: ``URL.set(password=None)`` leaves the password as it was (None means
    "unchanged" there), so the mask would be sent to the server as the password."""
    import sqlalchemy

    bare = sqlalchemy.engine.URL.create(url.drivername, username=url.username, password=None, host=url.host,
                                        port=url.port, database=url.database, query=url.query)
    return bare.render_as_string(hide_password=False)


def url_to_open(saved: str | None) -> str | None:
    """``saved`` as it is opened: a masked password (``***``, or ``%2A%2A%2A`` as SQLAlchemy quotes it) is
    dropped, so that the driver reads the password from where PostgreSQL users keep it (``PGPASSWORD`` or
    ``~/.pgpass``) and the mask never reaches the server. Any other URL is returned as it is."""
    if saved is None:
        return None
    try:
        import sqlalchemy

        parsed = sqlalchemy.engine.make_url(saved)
    except Exception:  # not a URL SQLAlchemy parses: opening it fails with its own error line
        return saved
    return _without_password(parsed) if parsed.password == MASK else saved


def same_server(first: str, second: str) -> bool:
    """Whether the storage URLs ``first`` and ``second`` name the same database as the same user: equal in
    everything but the password (driver, user, host, port, database and query, as written)."""
    try:
        import sqlalchemy

        return _without_password(sqlalchemy.engine.make_url(first)) == \
            _without_password(sqlalchemy.engine.make_url(second))
    except Exception:  # a URL SQLAlchemy does not parse is compared as text
        return first == second


def scrub(text: str, url: str | None) -> str:
    """``text`` with the password of ``url`` masked wherever it occurs (driver messages may quote the URL)."""
    password = _password(url)
    if password and password in text:
        text = text.replace(password, "***")
    return text
