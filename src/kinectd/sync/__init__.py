"""Sensor synchronisation: grouping free-running sensors' frames into frame sets."""

from kinectd.sync.matcher import (
    DEFAULT_ABSENT_AFTER_NS,
    DEFAULT_FRAME_PERIOD_NS,
    DEFAULT_TOLERANCE_NS,
    DEFAULT_WAIT_BUDGET_NS,
    FrameSet,
    FrameSetMatcher,
    MatcherParams,
    MatcherStats,
)

__all__ = [
    "DEFAULT_ABSENT_AFTER_NS",
    "DEFAULT_FRAME_PERIOD_NS",
    "DEFAULT_TOLERANCE_NS",
    "DEFAULT_WAIT_BUDGET_NS",
    "FrameSet",
    "FrameSetMatcher",
    "MatcherParams",
    "MatcherStats",
]
