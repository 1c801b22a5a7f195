"""The engine: windows per vehicle MAC, subgrid choice, tracks and calibration.

Synchronous, state in plain objects, time passed in (DESIGN.md). Depends on
``service.positioning`` and ``ap_agent.wire`` only.
"""

from service.engine.engine import (
    APReading,
    CalibrationAttempt,
    Engine,
    EngineSettings,
    EngineStats,
    Method,
    PositionFix,
)
from service.engine.registry import APInfo, Registry, RoadInfo, SubgridInfo
from service.engine.sequence import SequenceTracker, SeqVerdict

__all__ = [
    "APInfo",
    "APReading",
    "CalibrationAttempt",
    "Engine",
    "EngineSettings",
    "EngineStats",
    "Method",
    "PositionFix",
    "Registry",
    "RoadInfo",
    "SeqVerdict",
    "SequenceTracker",
    "SubgridInfo",
]
