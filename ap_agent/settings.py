"""Every setting of the AP agent, in one class.

Each comes, highest priority first, from the command line, an environment variable
``RSSI_AGENT_<NAME>`` (``RSSI_AGENT_AP_ID``, ``RSSI_AGENT_BATCH_PERIOD``...), a TOML file
given with ``--config`` (top-level keys named like the fields), or the default here.
List settings (``connect``, ``listen``) take a JSON list or comma-separated values from
the environment.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from contextvars import ContextVar
from pathlib import Path
from types import MappingProxyType
from typing import Annotated, Any, Literal

from pydantic import Field, field_validator, model_validator
from pydantic_settings import (
    BaseSettings,
    InitSettingsSource,
    NoDecode,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
)

from ap_agent.frames import FrameSelection
from ap_agent.sources.base import parse_spec
from ap_agent.wire import AP_ID_PATTERN, DEFAULT_PREFIX

ENV_PREFIX = "RSSI_AGENT_"

# The TOML file's values while load_settings() builds the settings: pydantic-settings
# fixes its sources per class, and the file is only known at run time.
_FILE_VALUES: ContextVar[Mapping[str, Any]] = ContextVar(
    "rssi_agent_file_values", default=MappingProxyType({})
)


class SettingsFileError(ValueError):
    """The ``--config`` file cannot be read or names unknown settings (one-line message)."""


def _endpoint_list(value: object) -> object:
    """Environment strings: a JSON list, or endpoints separated by commas."""
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            return json.loads(text)
        return [part.strip() for part in text.split(",") if part.strip()]
    return value


class AgentSettings(BaseSettings):
    """The agent's configuration. Units are in each field's description."""

    model_config = SettingsConfigDict(
        env_prefix=ENV_PREFIX, extra="forbid", frozen=True, validate_default=True
    )

    # -- identity and source
    ap_id: Annotated[
        str, Field(pattern=AP_ID_PATTERN, description="This AP's id, one zenoh key chunk.")
    ]
    source: Annotated[
        str,
        Field(description="Where frames come from: pcap:FILE, live:IFACE or sim:SCENARIO."),
    ]
    frames: Annotated[
        FrameSelection,
        Field(description="Frames that become observations: probe, mgmt or all."),
    ] = FrameSelection.PROBE
    speed: Annotated[
        float,
        Field(
            ge=0,
            allow_inf_nan=False,
            description="pcap replay pace: 1.0 follows capture timestamps, 0 is flat out.",
        ),
    ] = 1.0
    retime: Annotated[
        bool,
        Field(description="Stamp replayed frames with the time they are replayed, not captured."),
    ] = False

    # -- zenoh
    prefix: Annotated[
        str,
        Field(
            pattern=r"^[A-Za-z0-9_.-]+(/[A-Za-z0-9_.-]+)*$",
            description="Zenoh key prefix: keys are PREFIX/v1/obs/ID and so on.",
        ),
    ] = DEFAULT_PREFIX
    mode: Annotated[
        Literal["client", "peer"],
        Field(description="Zenoh mode: client of a router or centre, or a peer that connects."),
    ] = "client"
    connect: Annotated[
        list[str],
        NoDecode,
        Field(description="Zenoh endpoints to connect to, e.g. tcp/10.0.0.1:7447."),
    ] = []
    listen: Annotated[
        list[str],
        NoDecode,
        Field(description="Zenoh endpoints to listen on (peer mode); none by default."),
    ] = []
    zenoh_config: Annotated[
        Path | None,
        Field(description="Zenoh JSON5 config file, merged under these settings (TLS, auth)."),
    ] = None
    multicast_scouting: Annotated[
        bool, Field(description="Let zenoh discover routers by UDP multicast.")
    ] = False

    # -- batching, buffering, recovery
    batch_period: Annotated[
        float, Field(gt=0, le=60, allow_inf_nan=False, description="Batch period, seconds.")
    ] = 0.1
    max_batch: Annotated[
        int, Field(ge=1, le=100_000, description="Most observations in one batch.")
    ] = 200
    buffer_batches: Annotated[
        int,
        Field(ge=1, description="Batches kept while the link is down; beyond, oldest dropped."),
    ] = 1200
    cache_batches: Annotated[
        int,
        Field(ge=1, description="Batches the zenoh publisher cache keeps for centre recovery."),
    ] = 600
    resend_window: Annotated[
        float,
        Field(
            ge=0,
            allow_inf_nan=False,
            description=(
                "Batches published this long before a link loss was noticed may have been "
                "lost with it and are sent again when it returns, seconds (zenoh's lease)."
            ),
        ),
    ] = 10.0
    heartbeat: Annotated[
        float,
        Field(gt=0, allow_inf_nan=False, description="Miss-detection heartbeat period, seconds."),
    ] = 0.5
    retry_initial: Annotated[
        float,
        Field(
            gt=0,
            allow_inf_nan=False,
            description="Wait after a failed zenoh open (centre not up yet), seconds; doubles.",
        ),
    ] = 0.5
    retry_max: Annotated[
        float,
        Field(gt=0, allow_inf_nan=False, description="Longest wait between zenoh opens, seconds."),
    ] = 4.0
    drain_timeout: Annotated[
        float,
        Field(
            ge=0,
            allow_inf_nan=False,
            description="At exit, how long buffered batches may wait for the link, seconds.",
        ),
    ] = 5.0
    linger: Annotated[
        float,
        Field(
            ge=0,
            allow_inf_nan=False,
            description="At exit, how long the cache stays up for centre recovery, seconds.",
        ),
    ] = 1.0

    # -- probes
    probe_command: Annotated[
        str | None,
        Field(description="Command run on a probe request (makes the radio send probes)."),
    ] = None
    probe_timeout: Annotated[
        float,
        Field(gt=0, allow_inf_nan=False, description="Probe command time limit, seconds."),
    ] = 10.0

    # -- operation
    stats_interval: Annotated[
        float,
        Field(gt=0, allow_inf_nan=False, description="Period of the counters log line, seconds."),
    ] = 60.0
    log_level: Annotated[
        Literal["DEBUG", "INFO", "WARNING", "ERROR"], Field(description="Log level.")
    ] = "INFO"

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        file_settings = InitSettingsSource(settings_cls, dict(_FILE_VALUES.get()))
        return (init_settings, env_settings, file_settings)

    @field_validator("source")
    @classmethod
    def _source_spec(cls, value: str) -> str:
        parse_spec(value)
        return value

    @field_validator("connect", "listen", mode="before")
    @classmethod
    def _endpoints(cls, value: object) -> object:
        return _endpoint_list(value)

    @field_validator("log_level", mode="before")
    @classmethod
    def _upper(cls, value: object) -> object:
        return value.upper() if isinstance(value, str) else value

    @model_validator(mode="after")
    def _coherent(self) -> AgentSettings:
        if self.mode == "client" and not self.connect and self.zenoh_config is None:
            raise ValueError("client mode needs a connect endpoint (--connect tcp/HOST:PORT)")
        if self.retry_max < self.retry_initial:
            raise ValueError("retry_max must not be shorter than retry_initial")
        return self


def read_settings_file(path: Path) -> dict[str, Any]:
    """The settings in TOML file ``path``; :class:`SettingsFileError` if unusable."""
    try:
        with path.open("rb") as file:
            values = tomllib.load(file)
    except OSError as exc:
        raise SettingsFileError(f"cannot read {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SettingsFileError(f"{path} is not valid TOML: {exc}") from None
    unknown = sorted(set(values) - set(AgentSettings.model_fields))
    if unknown:
        raise SettingsFileError(f"{path}: unknown settings {', '.join(unknown)}")
    return values


@contextmanager
def _file_values(values: Mapping[str, Any]) -> Iterator[None]:
    token = _FILE_VALUES.set(MappingProxyType(dict(values)))
    try:
        yield
    finally:
        _FILE_VALUES.reset(token)


def load_settings(
    overrides: Mapping[str, Any] | None = None, config_file: Path | None = None
) -> AgentSettings:
    """Settings from ``overrides`` (the command line), the environment, then ``config_file``.

    Raises :class:`SettingsFileError` or pydantic's ``ValidationError``.
    """
    values = read_settings_file(config_file) if config_file is not None else {}
    with _file_values(values):
        return AgentSettings(**dict(overrides or {}))
