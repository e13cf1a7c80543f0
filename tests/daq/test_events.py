"""The event grammar: one home for the kinds, the outcomes and the trial record; the session
file's json schemas are generated from the dataclasses and hold for a recorded session."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader

from daq.events import EventKind, Outcome
from daq.session import SessionWriter, open_session
from daq.session.schemas import EVENT_SCHEMA, HEALTH_SCHEMA, JSON_SCHEMAS
from daq.stream import Event

SAMPLE = Path(__file__).resolve().parents[2] / "sample_data" / "demo_nominal_200hz.mcap"


def messages(path: Path, topic: str) -> list[dict[str, object]]:
    """The json messages of ``topic`` as stored in the file."""
    return [json.loads(bytes(m.data)) for m in open_session(path).messages([topic])]


def test_generated_schemas_hold_for_a_recorded_session() -> None:
    """Every event and health message of the demo session recorded by ``daq run`` is valid
    under the schemas generated from ``Event`` and ``Health``."""
    events, health = messages(SAMPLE, "/events"), messages(SAMPLE, "/health")
    assert len(events) > 100
    assert len(health) > 100
    event_v, health_v = (jsonschema.Draft202012Validator(s) for s in (EVENT_SCHEMA,
                                                                     HEALTH_SCHEMA))
    for msg in events:
        event_v.validate(msg)
    for msg in health:
        health_v.validate(msg)
    kinds = {m["kind"] for m in events}
    assert set(map(str, [EventKind.PROMPT, EventKind.HOLD_START, EventKind.TRIAL_END,
                         EventKind.SESSION_END])) <= kinds
    assert {m["outcome"] for m in events if m["kind"] == "trial_end"} <= set(Outcome)
    # the schema can fail: a kind or an outcome outside the grammar, a missing time
    bad = [{**events[0], "kind": "prompted"}, {**events[-1], "outcome": "done"},
           {k: v for k, v in health[0].items() if k != "t_ns"}]
    for msg, v in zip(bad, [event_v, event_v, health_v], strict=True):
        with pytest.raises(jsonschema.ValidationError):
            v.validate(msg)


def test_a_written_file_carries_the_generated_schemas(tmp_path: Path) -> None:
    path = tmp_path / "s.mcap"
    with SessionWriter(path, fsync=False) as w:
        w(Event(0, EventKind.SESSION_START))
        w(Event(1, EventKind.SESSION_END, outcome=Outcome.COMPLETED))
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    stored = {s.name: json.loads(s.data) for s in summary.schemas.values()}
    assert stored["wbv.Event"] == EVENT_SCHEMA == JSON_SCHEMAS["wbv.Event"]
    for msg in messages(path, "/events"):
        jsonschema.validate(msg, stored["wbv.Event"])
