"""A stand-in for ``openni.nite2`` (NiTE2 is proprietary and in no package): same API surface,
and it enforces NiTE's call order, raising on any call NiTE would reject or that leaks:
initialize before UserTracker; skeleton tracking started only for a user NiTE reported;
a frame released before the next is read; the tracker closed before unload.

User 1 appears in the first frame (state NEW), is tracked from the second frame on once
tracking was started, with the joints of ``POSE_MM`` (NiTE order, OpenNI world mm). With
``SECOND_USER`` set, user 2 (``POSE_MM`` moved 1 m along +x) appears in the second frame and
is tracked from the third, listed before user 1 (NiTE gives no order).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

POSE_MM = [
    (0.0, 600.0, 2000.0),  # HEAD
    (0.0, 400.0, 2000.0),  # NECK
    (-180.0, 380.0, 2000.0),  # LEFT_SHOULDER (OpenNI world: -x is the image's left)
    (180.0, 380.0, 2000.0),  # RIGHT_SHOULDER
    (-250.0, 120.0, 2000.0),  # LEFT_ELBOW
    (250.0, 120.0, 2000.0),  # RIGHT_ELBOW
    (-280.0, -120.0, 1950.0),  # LEFT_HAND
    (280.0, -120.0, 1950.0),  # RIGHT_HAND
    (0.0, 100.0, 2000.0),  # TORSO
    (-100.0, -150.0, 2000.0),  # LEFT_HIP
    (100.0, -150.0, 2000.0),  # RIGHT_HIP
    (-110.0, -550.0, 2000.0),  # LEFT_KNEE
    (110.0, -550.0, 2000.0),  # RIGHT_KNEE
    (-110.0, -950.0, 2050.0),  # LEFT_FOOT
    (110.0, -950.0, 2050.0),  # RIGHT_FOOT
]
CONFIDENCE = [1.0] * 14 + [0.0]  # the right foot is a guess
SECOND_USER = False


class CallOrderError(AssertionError):
    pass


@dataclass
class _P:
    x: float
    y: float
    z: float


@dataclass
class _Joint:
    position: _P
    positionConfidence: float  # noqa: N815 - the binding's field name


@dataclass
class _Skeleton:
    state: int
    joints: list[_Joint]


@dataclass
class _User:
    id: int
    state: int
    skeleton: _Skeleton


class _Frame:
    def __init__(self, tracker: UserTracker, users: list[_User]) -> None:
        self._tracker, self.users, self.closed = tracker, users, False

    def close(self) -> None:
        self.closed = True


_state: dict[str, Any] = {"initialized": False, "trackers": 0}
calls: list[str] = []


def initialize(dll_directories: Any = None) -> None:
    calls.append("initialize")
    _state["initialized"] = True


def unload() -> None:
    calls.append("unload")
    if _state["trackers"]:
        raise CallOrderError("unload while a UserTracker is open")
    _state["initialized"] = False


class UserTracker:
    def __init__(self, device: Any) -> None:
        calls.append("UserTracker")
        if not _state["initialized"]:
            raise CallOrderError("UserTracker before nite2.initialize")
        if device is None:
            raise CallOrderError("UserTracker needs an open openni2 Device")
        _state["trackers"] += 1
        self._frames = 0
        self._tracking: set[int] = set()
        self._last: _Frame | None = None
        self._reported: set[int] = set()

    def read_frame(self) -> _Frame:
        calls.append("read_frame")
        if self._last is not None and not self._last.closed:
            raise CallOrderError("read_frame before the previous frame was released")
        self._frames += 1
        users = [self._user(1, first_frame=1, shift_mm=0.0)]
        if SECOND_USER and self._frames >= 2:
            users.insert(0, self._user(2, first_frame=2, shift_mm=1000.0))
        self._last = _Frame(self, users)
        return self._last

    def _user(self, user_id: int, first_frame: int, shift_mm: float) -> _User:
        tracked = user_id in self._tracking and self._frames > first_frame
        joints = [
            _Joint(_P(p[0] + shift_mm, p[1], p[2]), c)
            for p, c in zip(POSE_MM, CONFIDENCE, strict=True)
        ]
        state = 3 if self._frames == first_frame else 1  # NEW, then VISIBLE
        self._reported.add(user_id)
        return _User(user_id, state, _Skeleton(2 if tracked else 0, joints))

    def start_skeleton_tracking(self, userid: int) -> None:
        calls.append(f"start_skeleton_tracking({userid})")
        if userid not in self._reported:
            raise CallOrderError(f"start_skeleton_tracking({userid}) for a user never reported")
        self._tracking.add(userid)

    def close(self) -> None:
        calls.append("UserTracker.close")
        _state["trackers"] -= 1
