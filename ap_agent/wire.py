"""The wire contract between AP agents and the centre (DESIGN.md, "Interfaces").

Zenoh key expressions under a configurable prefix (default ``rssi``), and the observation
batch: JSON, UTF-8, schema version 1.

.. code-block:: json

    {"v": 1, "ap_id": "L-0003", "boot": 1765539000123456789, "seq": 1842,
     "sent_at": 1765540000.250,
     "obs": [{"mac": "02:1a:2b:3c:4d:5e", "rssi": -67.5, "ts": 1765540000.112}]}

Both sides use this module: the agent builds :class:`ObservationBatch` and
:func:`encode_batch`; the centre's zenoh subscriber and its ``POST /v1/observations`` both
call :func:`decode_batch`, which checks the envelope as a whole and every observation on
its own, so one bad observation costs only itself. Imports pydantic and the standard
library only: an AP box never loads numpy, fastapi or sqlalchemy for it.
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

SCHEMA_VERSION: Literal[1] = 1
DEFAULT_PREFIX = "rssi"
RSSI_MIN_DBM = -120.0
RSSI_MAX_DBM = 0.0
AP_ID_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$"
"""AP ids are one zenoh key chunk: no ``/``, ``*``, ``$``, ``?`` or ``#``."""

_AP_ID_RE = re.compile(AP_ID_PATTERN)
_MAC_SEPARATED_RE = re.compile(r"^([0-9A-Fa-f]{2})([:-])((?:[0-9A-Fa-f]{2}\2){4}[0-9A-Fa-f]{2})$")
_MAC_BARE_RE = re.compile(r"^[0-9A-Fa-f]{12}$")


# -- key expressions ---------------------------------------------------------------------


def obs_key(ap_id: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Where agent ``ap_id`` publishes its observation batches."""
    return f"{prefix}/v1/obs/{ap_id}"


def obs_selector(prefix: str = DEFAULT_PREFIX) -> str:
    """Every agent's observation batches."""
    return f"{prefix}/v1/obs/**"


def liveliness_key(ap_id: str, prefix: str = DEFAULT_PREFIX) -> str:
    """The liveliness token agent ``ap_id`` holds while it runs."""
    return f"{prefix}/v1/ap/{ap_id}"


def liveliness_selector(prefix: str = DEFAULT_PREFIX) -> str:
    """Every agent's liveliness token."""
    return f"{prefix}/v1/ap/*"


def probe_key(ap_id: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Calibration round for ``ap_id``: "transmit probe frames now"."""
    return f"{prefix}/v1/probe/{ap_id}"


def position_key(mac: str, prefix: str = DEFAULT_PREFIX) -> str:
    """Where the centre publishes each fix of vehicle ``mac``."""
    return f"{prefix}/v1/pos/{mac}"


def position_selector(prefix: str = DEFAULT_PREFIX) -> str:
    """Every fix of every vehicle."""
    return f"{prefix}/v1/pos/**"


def ap_id_from_key(key: str) -> str:
    """The last chunk of a key expression such as ``rssi/v1/obs/L-0003``."""
    return key.rsplit("/", 1)[-1]


# -- values ------------------------------------------------------------------------------


def normalise_mac(value: str) -> str:
    """``02:1A:2B:3C:4D:5E``, ``02-1a-2b-3c-4d-5e`` or ``021a2b3c4d5e`` → lower-case colon form.

    Raises ``ValueError`` for anything else.
    """
    if _MAC_BARE_RE.match(value):
        hexdigits = value.lower()
    elif _MAC_SEPARATED_RE.match(value):
        hexdigits = re.sub(r"[:-]", "", value).lower()
    else:
        raise ValueError(f"not a MAC address: {value!r}")
    return ":".join(hexdigits[n : n + 2] for n in range(0, 12, 2))


def is_valid_ap_id(value: str) -> bool:
    """Whether ``value`` can be an AP id (one key chunk of at most 64 safe characters)."""
    return bool(_AP_ID_RE.match(value))


# -- the batch ---------------------------------------------------------------------------


class Observation(BaseModel):
    """One frame heard: transmitter MAC, signal strength and the AP's capture time."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    mac: Annotated[str, Field(description="Transmitter MAC, lower-case colon form.")]
    rssi: Annotated[
        float,
        Field(
            ge=RSSI_MIN_DBM,
            le=RSSI_MAX_DBM,
            allow_inf_nan=False,
            description="Signal strength, dBm, finite, in [-120, 0].",
        ),
    ]
    ts: Annotated[
        float,
        Field(allow_inf_nan=False, description="AP capture time, seconds since the epoch."),
    ]

    @field_validator("mac")
    @classmethod
    def _mac(cls, value: str) -> str:
        return normalise_mac(value)


class ObservationBatch(BaseModel):
    """What one agent heard in one batch period (DESIGN.md)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    v: Annotated[Literal[1], Field(description="Schema version.")] = SCHEMA_VERSION
    ap_id: Annotated[str, Field(pattern=AP_ID_PATTERN, description="The AP that heard these.")]
    boot: Annotated[
        int, Field(ge=0, description="Id of this run of the agent: its start time in ns.")
    ]
    seq: Annotated[int, Field(ge=0, description="Batch counter, 0 at each boot.")]
    sent_at: Annotated[
        float, Field(allow_inf_nan=False, description="Publication time, seconds since the epoch.")
    ]
    obs: Annotated[list[Observation], Field(description="The observations, any order.")]


def encode_batch(batch: ObservationBatch) -> bytes:
    """The batch as compact UTF-8 JSON."""
    payload = {
        "v": batch.v,
        "ap_id": batch.ap_id,
        "boot": batch.boot,
        "seq": batch.seq,
        "sent_at": batch.sent_at,
        "obs": [{"mac": o.mac, "rssi": o.rssi, "ts": o.ts} for o in batch.obs],
    }
    return json.dumps(payload, separators=(",", ":"), allow_nan=False).encode()


class BatchRejectedError(ValueError):
    """A whole batch was unusable; ``cause`` is a short counter label, ``detail`` says why."""

    def __init__(self, cause: str, detail: str) -> None:
        super().__init__(f"{cause}: {detail}")
        self.cause = cause
        self.detail = detail


@dataclass(slots=True)
class DecodedBatch:
    """A batch whose envelope was valid: its good observations and its rejects by cause."""

    batch: ObservationBatch
    rejected: Counter[str] = field(default_factory=Counter)
    errors: list[str] = field(default_factory=list)
    """One message per rejected observation: index, field and reason (for logs and 422s)."""


class _Envelope(BaseModel):
    # Strict: JSON gives ints and floats as they are; "12" or true is not a seq.
    model_config = ConfigDict(extra="forbid", strict=True)

    v: int
    ap_id: Annotated[str, Field(pattern=AP_ID_PATTERN)]
    boot: Annotated[int, Field(ge=0)]
    seq: Annotated[int, Field(ge=0)]
    sent_at: Annotated[float, Field(allow_inf_nan=False)]
    obs: list[Any]


def _number(value: object) -> float | None:
    # bool is an int in Python but never a measurement.
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


def check_observation(raw: object) -> tuple[Observation | None, str, str]:
    """Validate one raw observation; return ``(observation, "", "")`` or ``(None, cause, why)``.

    Causes: ``bad_observation`` (not an object, missing or unknown fields), ``bad_mac``,
    ``bad_rssi`` (not a finite number in [-120, 0] dBm) and ``bad_ts`` (not finite).
    """
    if not isinstance(raw, dict):
        return None, "bad_observation", f"an observation must be an object, got {raw!r:.60}"
    if raw.keys() != {"mac", "rssi", "ts"}:
        missing = {"mac", "rssi", "ts"} - raw.keys()
        extra = raw.keys() - {"mac", "rssi", "ts"}
        why = f"missing {sorted(missing)}" if missing else f"unknown fields {sorted(extra)}"
        return None, "bad_observation", why
    mac = raw["mac"]
    if not isinstance(mac, str):
        return None, "bad_mac", f"mac must be a string, got {mac!r:.40}"
    try:
        mac = normalise_mac(mac)
    except ValueError as exc:
        return None, "bad_mac", str(exc)
    rssi = _number(raw["rssi"])
    if rssi is None or not (math.isfinite(rssi) and RSSI_MIN_DBM <= rssi <= RSSI_MAX_DBM):
        return (
            None,
            "bad_rssi",
            f"rssi must be a finite number in [-120, 0] dBm, got {raw['rssi']!r:.40}",
        )
    ts = _number(raw["ts"])
    if ts is None or not math.isfinite(ts):
        return None, "bad_ts", f"ts must be a finite number of seconds, got {raw['ts']!r:.40}"
    return Observation.model_construct(mac=mac, rssi=rssi, ts=ts), "", ""


def decode_batch(payload: bytes | str | dict[str, Any]) -> DecodedBatch:
    """Decode and validate one batch: the envelope as a whole, each observation alone.

    Raises :class:`BatchRejectedError` when the envelope is unusable (causes ``bad_json``,
    ``bad_version``, ``bad_schema``); otherwise returns the batch with its valid
    observations, MACs normalised, and the invalid ones counted by cause.
    """
    if isinstance(payload, dict):
        raw = payload
    else:
        try:
            raw = json.loads(payload)
        except (UnicodeDecodeError, ValueError) as exc:
            raise BatchRejectedError("bad_json", f"payload is not UTF-8 JSON: {exc}") from None
    if not isinstance(raw, dict):
        raise BatchRejectedError("bad_schema", "a batch must be a JSON object")
    version = raw.get("v")
    if version != SCHEMA_VERSION or isinstance(version, bool):
        raise BatchRejectedError(
            "bad_version", f"schema version {version!r} is not supported (this side speaks 1)"
        )
    try:
        envelope = _Envelope.model_validate(raw)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "batch"
        raise BatchRejectedError("bad_schema", f"{where}: {first['msg']}") from None
    good: list[Observation] = []
    rejected: Counter[str] = Counter()
    errors: list[str] = []
    for index, item in enumerate(envelope.obs):
        observation, cause, why = check_observation(item)
        if observation is None:
            rejected[cause] += 1
            errors.append(f"obs[{index}]: {why}")
        else:
            good.append(observation)
    batch = ObservationBatch.model_construct(
        v=SCHEMA_VERSION,
        ap_id=envelope.ap_id,
        boot=envelope.boot,
        seq=envelope.seq,
        sent_at=envelope.sent_at,
        obs=good,
    )
    return DecodedBatch(batch, rejected, errors)
