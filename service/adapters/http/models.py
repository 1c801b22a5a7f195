"""REST request and response bodies (``/v1``). Input is checked here, once
(docs/conventions.md).

Ids of roads, APs and subgrids are one zenoh key chunk (``ap_agent.wire.AP_ID_PATTERN``);
MACs are accepted in colon, dash or bare form and served in lower-case colon form. Units:
metres (site frame), degrees for headings, dBm, seconds since the epoch.

Numbers and booleans in a body are strict, as on the wire: ``false`` is no heading and
``"12"`` no count (a JSON integer is a number; a JSON number is an integer when it has no
fraction, as JSON Schema has it).

An update's fields may be left out, never null: an absent field keeps its value
(``MISSING``), and the schema says so.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import MISSING, AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field

from ap_agent.wire import AP_ID_PATTERN, MAC_PATTERN, normalise_mac
from service.adapters.fixjson import fix_model

Id = Annotated[
    str,
    Field(
        pattern=AP_ID_PATTERN,
        description="1-64 characters: letters, digits, '_', '.', '-' (not first).",
        examples=["L-0003"],
    ),
]
# Constraints before validators: pydantic then checks them natively and states them in
# the JSON schema (after a validator they would be checked but left out of the schema).
Mac = Annotated[
    str,
    Field(
        pattern=MAC_PATTERN,
        description="MAC address: colon, dash or bare hex; served in lower-case colon form.",
        examples=["0a:1b:9e:4c:00:03"],
    ),
    AfterValidator(normalise_mac),
]


def json_integer(value: object) -> object:
    """An integer in a body is a JSON number without a fraction (JSON Schema counts 3.0 as
    one); a boolean or a string stays what it is, and the strict check refuses it."""
    if type(value) is float and value.is_integer():
        return int(value)
    return value


MAX_COORDINATE_M = 1.0e7
"""Largest site-frame coordinate magnitude accepted for a road or an AP (m)."""
Coordinate = Annotated[
    float,
    Field(
        strict=True,
        ge=-MAX_COORDINATE_M,
        le=MAX_COORDINATE_M,
        allow_inf_nan=False,
        description="Site-frame coordinate (m).",
    ),
]
Heading = Annotated[
    float,
    Field(
        strict=True,
        ge=-360.0,
        le=360.0,
        allow_inf_nan=False,
        description="Travel direction, degrees counter-clockwise from site +x.",
    ),
]
Dbm = Annotated[
    float,
    Field(
        strict=True,
        ge=-120.0,
        le=20.0,
        allow_inf_nan=False,
        description="A: RSSI at 1 m (dBm).",
        examples=[-40.0],
    ),
]
Lambda0 = Annotated[
    float,
    Field(
        strict=True,
        gt=0.0,
        le=10.0,
        allow_inf_nan=False,
        description="λ0: configured path-loss exponent, used until a calibration is accepted.",
        examples=[2.7],
    ),
]
Name = Annotated[
    str,
    Field(
        max_length=200,
        pattern=r"^[^\x00-\x1f\x7f]*$",
        description="Human-readable name (no control characters).",
    ),
]
Label = Annotated[
    Literal["A", "B", "C", "D"],
    Field(description="Label of the calibration's reference AP."),
]
Order = Annotated[
    int,
    Field(strict=True, ge=0, le=1_000_000, description="Place along the road (tie-break)."),
    BeforeValidator(json_integer),
]


class _In(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ErrorOut(BaseModel):
    """Every error: what went wrong, naming the field where one is at fault."""

    detail: str


# -- roads ---------------------------------------------------------------------------------


class RoadCreate(_In):
    """A straight road. Road-frame ``s`` runs along the heading from the origin, ``t`` to
    its left (m)."""

    id: Id
    name: Name = ""
    origin_x: Coordinate = 0.0
    origin_y: Coordinate = 0.0
    heading_deg: Heading = 0.0


class RoadUpdate(_In):
    """Fields to change; absent fields keep their value."""

    name: Name | MISSING = MISSING
    origin_x: Coordinate | MISSING = MISSING
    origin_y: Coordinate | MISSING = MISSING
    heading_deg: Heading | MISSING = MISSING


class RoadOut(BaseModel):
    id: str
    name: str
    origin_x: float
    origin_y: float
    heading_deg: float


# -- APs -----------------------------------------------------------------------------------


class APCreate(_In):
    """An access point at its surveyed position."""

    id: Id
    mac: Mac
    road_id: Id
    x: Coordinate
    y: Coordinate


class APUpdate(_In):
    """Fields to change (a moved AP: new ``x``, ``y``); absent fields keep their value."""

    mac: Mac | MISSING = MISSING
    road_id: Id | MISSING = MISSING
    x: Coordinate | MISSING = MISSING
    y: Coordinate | MISSING = MISSING


class APOut(BaseModel):
    id: str
    mac: str
    road_id: str
    x: float
    y: float
    online: Annotated[bool, Field(description="Its agent holds a zenoh liveliness token now.")] = (
        False
    )


# -- subgrids ------------------------------------------------------------------------------

ApIds = Annotated[
    tuple[Id, Id, Id, Id],
    Field(description="The subgrid's four APs in A, B, C, D order (docs/algorithm.md)."),
]


class SubgridCreate(_In):
    """Four APs of one road: A, B on one line in travel order, C across from B, D from A."""

    id: Id
    road_id: Id
    ap_ids: ApIds
    a_dbm: Dbm
    lambda0: Lambda0
    reference: Label = "A"
    order: Order = 0


class SubgridUpdate(_In):
    """Fields to change; absent fields keep their value. A new λ0 restarts calibration
    from it (the stored current λ is cleared)."""

    road_id: Id | MISSING = MISSING
    ap_ids: ApIds | MISSING = MISSING
    a_dbm: Dbm | MISSING = MISSING
    lambda0: Lambda0 | MISSING = MISSING
    reference: Label | MISSING = MISSING
    order: Order | MISSING = MISSING


class SubgridOut(BaseModel):
    id: str
    road_id: str
    ap_ids: tuple[str, str, str, str]
    a_dbm: float
    lambda0: float
    reference: str
    order: int
    lambda_current: Annotated[
        float | None, Field(description="Last accepted calibration (stored), if any.")
    ]
    lambda_updated_at: Annotated[
        float | None, Field(description="When it was accepted (s since the epoch).")
    ]
    lambda_in_force: Annotated[
        float | None,
        Field(description="The λ this centre ranges with now; null if it does not position it."),
    ]


# -- layout --------------------------------------------------------------------------------


class LayoutRequest(_In):
    """A road's regular layout: ``count`` APs on each of two parallel lines, ``spacing_m``
    apart, from the road's origin along its heading, and the ``count − 1`` subgrids of
    consecutive pairs (subgrid n = line-1 APs n, n+1 as A, B; line-2 APs n+1, n as C, D).

    Ids come from the templates, whose only placeholders are ``{road}``, ``{line}`` and
    ``{n}`` (``{n:03d}``: zero-padded to 3 digits). MACs are
    ``{mac_prefix}:LL:ii:ii`` with ``LL`` the ASCII code of the line name and ``ii:ii``
    the index along the line; the default prefix is ``0a:hh:hh``, ``hh:hh`` the first two
    bytes of the BLAKE2b hash of the road id.
    """

    spacing_m: Annotated[
        float,
        Field(strict=True, gt=0.0, le=10_000.0, allow_inf_nan=False, description="AP spacing (m)."),
    ]
    count: Annotated[
        int,
        Field(strict=True, ge=2, le=10_000, description="APs per line."),
        BeforeValidator(json_integer),
    ]
    width_m: Annotated[
        float,
        Field(
            strict=True,
            ge=-1000.0,
            le=1000.0,
            allow_inf_nan=False,
            description=(
                "Distance from the first line to the second (m): positive to the left of "
                "the heading, negative to the right; not 0."
            ),
        ),
    ]
    a_dbm: Dbm
    lambda0: Lambda0
    reference: Label = "A"
    mac_prefix: Annotated[
        str | None,
        Field(
            pattern=r"^[0-9A-Fa-f]{2}(:[0-9A-Fa-f]{2}){2}$",
            description="First three octets of every AP MAC (colon form).",
        ),
    ] = None
    line_names: Annotated[
        tuple[
            Annotated[str, Field(pattern=r"^[A-Za-z]$")],
            Annotated[str, Field(pattern=r"^[A-Za-z]$")],
        ],
        Field(description="One letter per line: the A/B line first."),
    ] = ("L", "R")
    ap_id_template: Annotated[str, Field(max_length=100, description="Id of AP n of a line.")] = (
        "{road}-{line}-{n:03d}"
    )
    subgrid_id_template: Annotated[str, Field(max_length=100, description="Id of subgrid n.")] = (
        "{road}-S-{n:03d}"
    )
    replace: Annotated[
        bool,
        Field(
            strict=True,
            description=(
                "Delete the road's APs and subgrids (and their calibrations) first; without "
                "it a road that has any gets 409."
            ),
        ),
    ] = False


class LayoutOut(BaseModel):
    road: RoadOut
    aps: list[APOut]
    subgrids: list[SubgridOut]


# -- calibrations --------------------------------------------------------------------------


class PeerOut(BaseModel):
    ap_id: str
    samples: Annotated[int, Field(description="Samples the reference heard from this peer.")]
    t_bar: Annotated[
        float | None, Field(description="T̄: filtered RSSI (dBm) when the peer was used.")
    ]
    lambda_: Annotated[
        float | None, Field(alias="lambda", description="λ of this peer when it was used.")
    ]


class CalibrationOut(BaseModel):
    """One calibration attempt, accepted or not."""

    id: int
    subgrid_id: str
    at: Annotated[float, Field(description="When (s since the epoch).")]
    trigger: Annotated[Literal["timer", "manual"], Field(description="What started it.")]
    accepted: bool
    lambda_: Annotated[
        float | None, Field(alias="lambda", description="λ computed (null: no peer qualified).")
    ]
    lambda_in_force: Annotated[float, Field(description="λ ranging uses after the attempt.")]
    a_dbm: float
    reference: str
    reason: Annotated[str | None, Field(description="Why it was rejected.")]
    peers: dict[str, PeerOut]


class CalibrationList(BaseModel):
    subgrid_id: str
    calibrations: Annotated[list[CalibrationOut], Field(description="Newest first.")]


# -- vehicles ------------------------------------------------------------------------------


if TYPE_CHECKING:
    FixOut = BaseModel
    APReadingOut = BaseModel
    FilteredOut = BaseModel
else:
    # Declared once, with the fix's JSON and history row (service.adapters.fixjson).
    FixOut, APReadingOut, FilteredOut = fix_model()


class VehicleList(BaseModel):
    now: Annotated[float, Field(description="The centre's clock as it answered (s).")]
    since: Annotated[float, Field(description="Vehicles with a fix since then (s).")]
    stale_after_s: Annotated[
        float,
        Field(
            description=(
                "A vehicle no AP has heard for longer than this (s) is stale: the tracker no "
                "longer predicts it (the centre's predict_for_s)."
            )
        ),
    ]
    vehicles: Annotated[list[FixOut], Field(description="Latest fix of each vehicle, by MAC.")]
    stale: Annotated[
        list[str],
        Field(
            description=(
                "MACs of the listed vehicles that are stale: their latest fix made from "
                "readings (not predicted) is older than stale_after_s."
            )
        ),
    ]


class TrackOut(BaseModel):
    mac: str
    fixes: Annotated[list[FixOut], Field(description="Oldest first.")]
    truncated: Annotated[
        bool, Field(description="More fixes match: ask again from the last one's ts.")
    ]


# -- observations and health ---------------------------------------------------------------


class IngestOut(BaseModel):
    """What became of a posted batch."""

    ap_id: str | None
    accepted: Annotated[int, Field(description="Observations the engine took.")]
    rejected: Annotated[dict[str, int], Field(description="Rejected observations by cause.")]
    duplicate: Annotated[bool, Field(description="The batch had been received before.")]
    errors: Annotated[list[str], Field(description="Why observations were rejected (first 20).")]


class DatabaseHealth(BaseModel):
    ok: bool
    backend: str
    latency_ms: float | None
    error: str | None


class EngineHealth(BaseModel):
    ok: bool
    lag_s: Annotated[float, Field(description="Time since windows were last closed (s).")]
    method: str
    open_windows: int
    tracks: int
    roads: int
    aps: int
    subgrids: int
    windows_closed: int
    vehicles: Annotated[int, Field(description="Vehicles kept (admitted) now.")] = 0
    vehicles_evicted: Annotated[
        int, Field(description="Vehicles evicted to make room under max_vehicles.")
    ] = 0
    predictions_dropped: Annotated[
        int, Field(description="Predictions not made beyond max_predictions_per_window.")
    ] = 0
    windows_recovered: Annotated[
        int, Field(description="Windows from before a restart positioned afterwards.")
    ] = 0


class IngestHealth(BaseModel):
    batches: int
    observations: int
    rejected: Annotated[
        dict[str, int],
        Field(description="Rejects by cause: batches for batch causes, else observations."),
    ]
    sequence_gaps: Annotated[int, Field(description="Batches found missing (seq jumps).")]
    sequence_recovered: Annotated[int, Field(description="Missing batches that came later.")]
    sequence_duplicates: Annotated[int, Field(description="Batches received again.")] = 0


class CalibrationHealth(BaseModel):
    accepted: int
    rejected: int
    persisted: int
    pending: int
    dropped: int


class HistoryHealth(BaseModel):
    buffered: int
    capacity: int
    written: int
    dropped: int
    refused: Annotated[int, Field(description="Rows the database refused (bad data), dropped.")]
    failing: bool
    error: str | None


class AgentsHealth(BaseModel):
    registered: Annotated[int, Field(description="APs in the registry.")]
    owned: Annotated[int, Field(description="APs on the roads this centre positions.")]
    online: Annotated[int, Field(description="APs whose agent is online (liveliness).")]
    owned_online: Annotated[int, Field(description="Owned APs online.")]


class ZenohHealth(BaseModel):
    """The zenoh bus: its session and counters (all 0 when zenoh is off)."""

    enabled: bool
    mode: str | None = None
    session_open: bool = False
    routers: Annotated[int, Field(description="Routers the session is connected to.")] = 0
    peers: Annotated[int, Field(description="Peers the session is connected to.")] = 0
    clients: Annotated[int, Field(description="Clients (agents) connected to it.")] = 0
    subscriptions: Annotated[int, Field(description="Observation keys subscribed.")] = 0
    batches_received: int = 0
    queue_depth: Annotated[int, Field(description="Batches waiting to be ingested.")] = 0
    queue_capacity: int = 0
    queue_dropped: Annotated[
        int, Field(description="Batches dropped: too large, or the queue full (below).")
    ] = 0
    queue_dropped_too_large: Annotated[
        int, Field(description="Of those, batches larger than zenoh_max_batch_bytes.")
    ] = 0
    queue_dropped_full: Annotated[
        int, Field(description="Of those, batches that found zenoh_queue_size waiting.")
    ] = 0
    queue_dropped_bytes: Annotated[
        int, Field(description="Of those, batches that would exceed zenoh_queue_bytes.")
    ] = 0
    queue_bytes: Annotated[int, Field(description="Payload bytes waiting to be ingested.")] = 0
    queue_bytes_capacity: int = 0
    batches_missed: Annotated[
        int, Field(description="Batches lost beyond the agents' recovery caches.")
    ] = 0
    queue_expired: Annotated[
        int,
        Field(
            description="Batches dropped unread: they waited in the queue until every "
            "window they could feed had closed (a centre that fell behind)."
        ),
    ] = 0
    fixes_offered: Annotated[int, Field(description="Fixes handed to the publisher.")] = 0
    puts: Annotated[int, Field(description="Fixes and probe commands put.")] = 0
    publish_queue: int = 0
    publish_dropped: int = 0
    publish_errors: int = 0
    probes_sent: Annotated[int, Field(description="Probe commands sent to APs.")] = 0


class WebSocketHealth(BaseModel):
    clients: Annotated[int, Field(description="Connected now.")] = 0
    connected: Annotated[int, Field(description="Accepted since start.")] = 0
    refused: Annotated[int, Field(description="Refused: token or filters.")] = 0
    sent: int = 0
    dropped: Annotated[int, Field(description="Fixes dropped for slow clients.")] = 0
    queued: int = 0
    queue_size: Annotated[int, Field(description="Queue bound per client.")] = 0


class HealthOut(BaseModel):
    status: Annotated[
        Literal["ok", "degraded"],
        Field(
            description=(
                "ok (HTTP 200): the database answers, windows close on time and history "
                "is being written; else degraded (HTTP 503)."
            )
        ),
    ]
    reasons: Annotated[
        list[str],
        Field(description="Why the status is degraded, one line each; empty when ok."),
    ] = []
    time: float
    uptime_s: float
    database: DatabaseHealth
    engine: EngineHealth
    ingest: IngestHealth
    calibrations: CalibrationHealth
    history: HistoryHealth
    aps_online: Annotated[
        list[str], Field(description="Ids of the APs whose agent is online, sorted.")
    ]
    agents: AgentsHealth
    zenoh: ZenohHealth
    websocket: WebSocketHealth


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` for the given error statuses, all with :class:`ErrorOut`."""
    meaning = {
        401: "Missing or invalid API token.",
        403: "The token may not do this (a read token on a write endpoint).",
        404: "No such id.",
        409: "Conflicts with what is registered.",
        413: "Request body too large.",
        422: "Invalid input; the detail names the field.",
        503: "The database is unavailable.",
    }
    responses: dict[int | str, dict[str, Any]] = {}
    for code in codes:
        if code == 413:
            # Said by the body limit before any route runs, as plain text.
            text = {"text/plain": {"schema": {"type": "string"}}}
            responses[code] = {"description": meaning[code], "content": text}
        else:
            responses[code] = {"model": ErrorOut, "description": meaning[code]}
    return responses
