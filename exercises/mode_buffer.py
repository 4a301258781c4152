"""Exercise: the mode-switching buffer of the hybrid executor (notebook 09).

Goal
    In dense mode, every action the dense policy outputs carries a *mode value*: about 0 when the
    demonstrator would be back in waypoint mode, 1 while it works precisely, 2 when the task is
    done. One noisy value must not throw the robot out of the precise phase, so the executor
    buffers the values and decides only on a full window of them (paper appendix C: window 5,
    thresholds 0.5 and 1.3).

What to implement
    ``mode_buffer(mode_values, window=5, to_waypoint=0.5, to_terminate=1.3) -> list of str``

    Push the values in order into a buffer. After each value, answer what the executor does
    next: ``'dense'``, ``'waypoint'`` or ``'terminate'``.

    * While the buffer holds fewer than ``window`` values, answer ``'dense'``.
    * When it holds ``window`` values: if all are below ``to_waypoint`` (strictly), answer
      ``'waypoint'``; if all are above ``to_terminate`` (strictly), answer ``'terminate'``;
      otherwise answer ``'dense'``. In every case, clear the buffer (the windows do not overlap).

    Return one answer per value (the real executor stops at the first non-'dense' answer; here
    you keep going, so the check sees every window).

Evaluation criterion
    ``python -m sphinx_lab.exercises check mode_buffer`` passes: your answers equal
    ``sphinx_lab.hybrid.mode_decisions`` on short and long value sequences, other windows and
    thresholds, and the edge cases (values exactly at a threshold, a mixed window, window 1).

Expected time: 10 minutes.
"""

from typing import List, Sequence


def mode_buffer(mode_values: Sequence[float], window: int = 5, to_waypoint: float = 0.5, to_terminate: float = 1.3) -> List[str]:
    """One decision ('dense', 'waypoint' or 'terminate') after each mode value."""
    # ------------------------------------ YOUR CODE HERE ------------------------------------
    # keep a list `buf`; append each value; when len(buf) == window decide, then clear it
    raise NotImplementedError("YOUR CODE HERE: implement the mode buffer")
    # -----------------------------------------------------------------------------------------
