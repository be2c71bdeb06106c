"""Rerun recordings of every computed curve: their layout and sets, writing, reading back, CSV export."""

from .export import EXPORT_HEADER, export_csv, export_rows
from .read import read_recording
from .types import (
    APPLICATION_ID,
    MEASURED,
    RESERVED,
    SWEEP_KEYS,
    TIMELINES,
    CurveSet,
    Drawing,
    EntityInfo,
    MeasuredSet,
    RecordingContents,
    RunSummary,
    Series,
    entity_part,
)
from .write import (
    actuator_properties,
    curves_from_equilibria,
    log_equilibria,
    log_predictions,
    measured_from_rows,
    sweep_conditions,
)
from .writer import write_recording

__all__ = [
    "APPLICATION_ID", "EXPORT_HEADER", "MEASURED", "RESERVED", "SWEEP_KEYS", "TIMELINES",
    "CurveSet", "Drawing", "EntityInfo", "MeasuredSet", "RecordingContents", "RunSummary", "Series",
    "actuator_properties", "curves_from_equilibria", "entity_part", "export_csv", "export_rows",
    "log_equilibria", "log_predictions", "measured_from_rows", "read_recording", "sweep_conditions",
    "write_recording",
]
