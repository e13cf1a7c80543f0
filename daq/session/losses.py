"""What damage in a session file costs its trials: the attempts whose steady window or own
events lie in a damaged part are marked ``invalid``, with why.
"""

from __future__ import annotations

from daq.events import EventKind, Outcome, TrialRecord
from daq.session import schemas
from daq.session.contents import Damage
from daq.session.counts import (
    Loss,
)
from daq.stream import Event


def merged_damages(damages: list[Damage]) -> list[Damage]:
    """Damaged parts in file order, adjacent ones of the same chunk joined."""
    out: list[Damage] = []
    for d in sorted(damages, key=lambda d: (d.start, d.end)):
        if out and out[-1].end == d.start and d.what.startswith("unreadable"):
            out[-1] = Damage(out[-1].start, d.end, out[-1].what)
        else:
            out.append(d)
    return out


def mark_losses(records: list[TrialRecord], events: list[Event], found: list[Loss]) -> None:
    """Mark the attempts that lost data in a damaged part of the file ``invalid``.

    An attempt loses its numbers when samples of its steady window are missing, or when
    trial events of its own may be missing: a span of lost events that lies after its prompt
    (or its first event, if the prompt is lost) and before its trial_end (or, without one,
    up to the next event kept). Samples lost outside the steady window are noted only.
    """
    prompts = {(e.trial_id, e.t_ns) for e in events if e.kind == EventKind.PROMPT}
    ends = {(e.trial_id, e.t_ns) for e in events if e.kind == EventKind.TRIAL_END}
    lost_events = [x for x in found if x.topic == schemas.EVENTS_TOPIC]
    lost_samples = [x for x in found if x.topic.startswith(schemas.SAMPLES_PREFIX)]
    for rec in records:
        # its own events lie after its prompt (at its first event: the prompt may be lost)
        # and up to its trial_end (without one: up to the next event kept)
        after = rec.start_ns if (rec.trial_id, rec.start_ns) in prompts else rec.start_ns - 1
        until = rec.end_ns if (rec.trial_id, rec.end_ns) in ends else rec.end_ns + 1
        why: list[str] = []
        n_ev = sum(x.messages for x in lost_events if x.overlaps(after + 1, until))
        if n_ev:
            why.append(f"{n_ev} of its events lost in a damaged part of the file")
        hold = rec.hold_start_ns, rec.hold_end_ns
        noted: list[str] = []
        for x in lost_samples:
            what = f"{x.seconds():.1f} s of {x.topic[len(schemas.SAMPLES_PREFIX):]} samples"
            if hold[0] is not None and hold[1] is not None and x.overlaps(hold[0] + 1, hold[1]):
                why.append(f"{what} of its steady window lost in a damaged part of the file")
            elif x.overlaps(rec.start_ns, rec.end_ns):
                noted.append(f"{what} outside its steady window lost in a damaged part")
        if noted:
            rec.extra["damage"] = "; ".join(noted)
        if why and (rec.status == Outcome.COMPLETED or rec.reason == "no trial_end recorded"):
            rec.status = Outcome.INVALID
            rec.reason = "; ".join(why)
