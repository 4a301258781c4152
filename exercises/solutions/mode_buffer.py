"""Solution of the ``mode_buffer`` exercise (see ``exercises/mode_buffer.py``)."""

from typing import List, Sequence


def mode_buffer(mode_values: Sequence[float], window: int = 5, to_waypoint: float = 0.5, to_terminate: float = 1.3) -> List[str]:
    """One decision ('dense', 'waypoint' or 'terminate') after each mode value."""
    out, buf = [], []
    for v in mode_values:
        buf.append(float(v))
        if len(buf) < window:
            out.append("dense")
            continue
        if all(x < to_waypoint for x in buf):
            out.append("waypoint")
        elif all(x > to_terminate for x in buf):
            out.append("terminate")
        else:
            out.append("dense")
        buf = []
    return out
