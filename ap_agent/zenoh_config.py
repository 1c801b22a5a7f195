"""Zenoh session configuration and error text, shared by the agent and the centre.

Both build their session the same way: the operator's JSON5 file (TLS, user and password,
access control), if any, under the explicit settings. Mode and multicast scouting always
come from the settings; listen endpoints too, unless the file sets its own and the
settings did not name any explicitly: zenoh's own default listens on every interface, so
it never applies; connect endpoints come from the settings when given.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Final

import zenoh

_RUST_LOCATION: Final = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")
_JSON5_MESSAGE: Final = re.compile(r'msg: "(.*?)"')


def describe_zenoh_error(exc: BaseException) -> str:
    """A zenoh error as one readable line: no Rust source locations, no debug wrapping."""
    text = _RUST_LOCATION.sub("", str(exc))
    inner = _JSON5_MESSAGE.search(text)
    if inner:
        text = inner.group(1)
    return " ".join(text.split())


def _default_listen() -> Any:
    """zenoh's own default listen endpoints (every interface), as ``get_json`` gives them."""
    return zenoh.Config().get_json("listen/endpoints")


def session_config(
    *,
    config_file: Path | None,
    mode: str,
    multicast_scouting: bool,
    listen: Sequence[str],
    connect: Sequence[str],
    listen_explicit: bool,
) -> zenoh.Config:
    """The session's configuration: ``config_file`` (if any) under these settings.

    ``listen_explicit`` says whether the operator named the listen endpoints (so that an
    empty list given on purpose, "listen nowhere", still wins over the file); an empty
    ``connect`` leaves the file's. Raises ``ValueError`` naming the problem for an
    unreadable or invalid file or value.
    """
    try:
        config = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    except zenoh.ZError as exc:
        raise ValueError(f"{config_file}: {describe_zenoh_error(exc)}") from None
    file_listens = (
        config_file is not None and config.get_json("listen/endpoints") != _default_listen()
    )
    try:
        config.insert_json5("mode", json.dumps(mode))
        config.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
        if listen_explicit or not file_listens:
            config.insert_json5("listen/endpoints", json.dumps(list(listen)))
        if connect:
            config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    except zenoh.ZError as exc:
        raise ValueError(describe_zenoh_error(exc)) from None
    return config
