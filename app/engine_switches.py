"""The Tracker switches a live replay drives (derived from :data:`filters.tracker.SWITCH_NAMES`).

Switch names are defined once, in ``filters.tracker``; the engine and the panel drive the ones derived
here: each ``<kind>_r_scale`` and its update switch ``<kind>``, the choice switches, and the GNSS
outage.
"""

from __future__ import annotations

import functools

#: A Tracker switch ``<kind>_r_scale`` scales the measurement covariance of the update switch ``<kind>``.
R_SCALE_SUFFIX = "_r_scale"
#: The Tracker switch that suspends GNSS updates (the engine sets it on every run at once).
OUTAGE_SWITCH = "gnss_outage"


@functools.cache
def live_switches() -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The switches of :data:`filters.tracker.SWITCH_NAMES` a replay drives live, derived from it:
    ``(update switches, their R scales)``, e.g. ``(("gnss", "wminet"), ("gnss_r_scale",
    "wminet_r_scale"))``. With :data:`OUTAGE_SWITCH` they are :func:`switch_names`; the Tracker's other
    switches stay as the run's configuration set them. (Imported on first use: the slow import of
    ``filters`` is paid only by a process that filters.)"""
    from filters.tracker import SWITCH_NAMES

    scales = tuple(n for n in SWITCH_NAMES if n.endswith(R_SCALE_SUFFIX))
    updates = tuple(n.removesuffix(R_SCALE_SUFFIX) for n in scales)
    missing = [n for n in (*updates, OUTAGE_SWITCH) if n not in SWITCH_NAMES]
    if missing:
        raise RuntimeError(f"filters.tracker.SWITCH_NAMES lacks {missing}")
    return updates, scales


@functools.cache
def choice_switches() -> dict[str, tuple[str, ...]]:
    """The switches of :data:`filters.tracker.SWITCH_NAMES` that take one of a fixed set of strings
    (:data:`filters.tracker.SWITCH_CHOICES`, e.g. ``wminet_anchor``: ``("dr", "filter")``), driven live."""
    from filters.tracker import SWITCH_CHOICES, SWITCH_NAMES

    return {n: tuple(v) for n, v in SWITCH_CHOICES.items() if n in SWITCH_NAMES}


def switch_names() -> tuple[str, ...]:
    """Every switch the engine accepts: the update switches, their R scales, the choice switches, the
    GNSS outage."""
    updates, scales = live_switches()
    return (*updates, *scales, *choice_switches(), OUTAGE_SWITCH)
