"""BVH motion capture files as simulator motion: parse, forward kinematics, Kinect v1 mapping.

`parse_bvh` / `read_bvh` give a :class:`BvhMotion` (the hierarchy and the raw channel values);
:meth:`BvhMotion.positions` runs forward kinematics in file units, following each joint's own
CHANNELS line (rotation order as listed, position channels on any joint). `to_kinect_v1` maps
a known naming scheme (:class:`BvhScheme`) onto the 20 Kinect v1 joints in metres, y up,
floor at y = 0, and `resample` brings the result to the sensor rate by time.

Shapes: T frames, J BVH joints, C channels in total, E End Sites. See docs/simulator.md,
"Motion from BVH".
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np
import numpy.typing as npt

from kinectd.errors import KinectdError
from kinectd.skeleton.topology import KINECT_V1

FloatArray = npt.NDArray[np.float64]

_log = logging.getLogger(__name__)

_POSITION_AXES = {"Xposition": 0, "Yposition": 1, "Zposition": 2}
_ROTATION_AXES = {"Xrotation": 0, "Yrotation": 1, "Zrotation": 2}
_CHANNEL_NAMES = frozenset(_POSITION_AXES) | frozenset(_ROTATION_AXES)

# A Frame Time written with few digits (".0083333") is snapped to the exact 1/n s it stands
# for, so that 120 -> 30 fps resampling hits every 4th frame exactly instead of drifting.
_FRAME_RATE_SNAP_REL = 1e-4

# Exact-sample tolerance of `resample`, in frames.
_SAMPLE_SNAP_FRAMES = 1e-6

# The prefix that names an End Site (by its parent joint) in a mapping table.
END_SITE_PREFIX = "End:"


class BvhError(KinectdError, ValueError):
    """A BVH file that cannot be read or mapped, with where and why.

    ``str(error)`` is ``"FILE:LINE: problem"`` (``"FILE: problem"`` when no line applies).
    """

    def __init__(self, file: str, line: int | None, problem: str) -> None:
        self.file = file
        self.line = line
        self.problem = problem
        where = f"{file}:{line}" if line is not None else file
        super().__init__(f"{where}: {problem}")


@dataclass(frozen=True)
class BvhMotion:
    """A parsed BVH file.

    ``joints`` (J names, file order = depth-first), ``parents`` (J indices, -1 for the root),
    ``offsets`` (J, 3) in file units, ``channels`` (J tuples of channel names such as
    ``"Xposition"``, ``"Zrotation"``, in file order), ``frame_time_s``, ``frames`` (T, C)
    float64 with the channels of all joints concatenated in joint order (rotations in
    degrees). ``end_sites``: (parent joint index, offset in file units) of each End Site.
    ``file`` names the source in errors; ``joint_lines`` the line of each joint's
    ROOT/JOINT keyword.
    """

    joints: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: FloatArray
    channels: tuple[tuple[str, ...], ...]
    frame_time_s: float
    frames: FloatArray
    end_sites: tuple[tuple[int, tuple[float, float, float]], ...] = ()
    file: str = "<string>"
    joint_lines: tuple[int, ...] = field(default=())

    @property
    def num_frames(self) -> int:
        """T."""
        return int(self.frames.shape[0])

    def joint_index(self, name: str) -> int:
        """Index of a joint by its exact name (raises BvhError when absent)."""
        try:
            return self.joints.index(name)
        except ValueError:
            raise BvhError(self.file, None, f"no joint named {name!r}") from None

    def global_transforms(self) -> tuple[FloatArray, FloatArray]:
        """World rotation (T, J, 3, 3) and position (T, J, 3, file units) of every joint."""
        T, J = self.num_frames, len(self.joints)
        rotations = np.empty((T, J, 3, 3))
        positions = np.empty((T, J, 3))
        column = 0
        for j in range(J):
            translation = np.broadcast_to(self.offsets[j], (T, 3)).copy()
            local = np.broadcast_to(np.eye(3), (T, 3, 3)).copy()
            for name in self.channels[j]:
                values = self.frames[:, column]
                column += 1
                if name in _POSITION_AXES:
                    # A position channel replaces that component of the offset (Bandai
                    # files animate every joint's translation; the root's always is).
                    translation[:, _POSITION_AXES[name]] = values
                else:
                    # Listed order composes left to right: "Z X Y" is Rz @ Rx @ Ry.
                    local = local @ _axis_rotation(_ROTATION_AXES[name], values)
            parent = self.parents[j]
            if parent < 0:
                rotations[:, j] = local
                positions[:, j] = translation
            else:
                rotations[:, j] = rotations[:, parent] @ local
                positions[:, j] = positions[:, parent] + np.einsum(
                    "tab,tb->ta", rotations[:, parent], translation
                )
        return rotations, positions

    def positions(self) -> FloatArray:
        """World positions (T, J, 3) of the joints in FILE units, by forward kinematics."""
        return self.global_transforms()[1]

    def end_site_positions(self) -> FloatArray:
        """World positions (T, E, 3) of the End Sites in file units."""
        rotations, positions = self.global_transforms()
        out = np.empty((self.num_frames, len(self.end_sites), 3))
        for e, (parent, offset) in enumerate(self.end_sites):
            out[:, e] = positions[:, parent] + rotations[:, parent] @ np.asarray(offset)
        return out


def _axis_rotation(axis: int, angles_deg: FloatArray) -> FloatArray:
    """Right-handed rotations (T, 3, 3) about x/y/z (axis 0/1/2) by angles (T,) degrees."""
    a = np.radians(angles_deg)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros((a.shape[0], 3, 3))
    i, k = [(1, 2), (2, 0), (0, 1)][axis]
    out[:, axis, axis] = 1.0
    out[:, i, i] = c
    out[:, k, k] = c
    out[:, i, k] = -s
    out[:, k, i] = s
    return out


# --------------------------------------------------------------------------------------------
# Parsing


class _Tokens:
    """Whitespace tokens of the HIERARCHY section with their 1-based line numbers."""

    def __init__(self, lines: Sequence[str], file: str) -> None:
        self.file = file
        self.items: list[tuple[str, int]] = []
        self.end_line = len(lines)
        self.motion_line: int | None = None
        for number, line in enumerate(lines, start=1):
            words = line.split()
            if words and words[0] == "MOTION":
                self.motion_line = number
                break
            self.items.extend((w, number) for w in words)
        self.pos = 0

    def error(self, problem: str, line: int | None = None) -> BvhError:
        if line is None:
            line = self.items[self.pos][1] if self.pos < len(self.items) else self.last_line()
        return BvhError(self.file, line, problem)

    def last_line(self) -> int:
        return self.motion_line if self.motion_line is not None else self.end_line

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise self.error(f"unexpected end of HIERARCHY, expected {what}")
        item = self.items[self.pos]
        self.pos += 1
        return item

    def expect(self, word: str) -> int:
        token, line = self.next(repr(word))
        if token != word:
            raise BvhError(self.file, line, f"expected {word!r}, found {token!r}")
        return line

    def peek(self) -> str | None:
        return self.items[self.pos][0] if self.pos < len(self.items) else None

    def number(self, what: str) -> float:
        token, line = self.next(what)
        return _parse_float(token, self.file, line, what)


def _parse_float(token: str, file: str, line: int, what: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise BvhError(file, line, f"bad number {token!r} ({what})") from None
    if not math.isfinite(value):
        raise BvhError(file, line, f"non-finite number {token!r} ({what})")
    return value


@dataclass
class _Hierarchy:
    joints: list[str] = field(default_factory=list)
    parents: list[int] = field(default_factory=list)
    offsets: list[tuple[float, float, float]] = field(default_factory=list)
    channels: list[tuple[str, ...]] = field(default_factory=list)
    lines: list[int] = field(default_factory=list)
    end_sites: list[tuple[int, tuple[float, float, float]]] = field(default_factory=list)


def _parse_offset(tokens: _Tokens) -> tuple[float, float, float]:
    tokens.expect("OFFSET")
    return (tokens.number("OFFSET x"), tokens.number("OFFSET y"), tokens.number("OFFSET z"))


def _parse_joint(tokens: _Tokens, tree: _Hierarchy, parent: int, keyword_line: int) -> None:
    name, name_line = tokens.next("a joint name")
    if name in ("{", "}"):
        raise BvhError(tokens.file, name_line, "joint without a name")
    if name in tree.joints:
        raise BvhError(tokens.file, name_line, f"duplicate joint name {name!r}")
    tokens.expect("{")
    offset = _parse_offset(tokens)
    channels: tuple[str, ...] = ()
    if tokens.peek() == "CHANNELS":
        tokens.next("CHANNELS")
        count_token, count_line = tokens.next("the channel count")
        if not count_token.isdigit():
            raise BvhError(tokens.file, count_line, f"bad channel count {count_token!r}")
        names = []
        for _ in range(int(count_token)):
            channel, channel_line = tokens.next(f"{count_token} channel names")
            if channel not in _CHANNEL_NAMES:
                raise BvhError(
                    tokens.file, channel_line, f"unknown channel {channel!r} of joint {name!r}"
                )
            names.append(channel)
        if len(set(names)) != len(names):
            raise BvhError(tokens.file, count_line, f"repeated channel in joint {name!r}")
        channels = tuple(names)
    index = len(tree.joints)
    tree.joints.append(name)
    tree.parents.append(parent)
    tree.offsets.append(offset)
    tree.channels.append(channels)
    tree.lines.append(keyword_line)
    while True:
        token, line = tokens.next(f"JOINT, End Site or '}}' closing joint {name!r}")
        if token == "}":
            return
        if token == "JOINT":
            _parse_joint(tokens, tree, index, line)
        elif token == "End":
            tokens.expect("Site")
            tokens.expect("{")
            tree.end_sites.append((index, _parse_offset(tokens)))
            tokens.expect("}")
        else:
            raise BvhError(tokens.file, line, f"unexpected {token!r} in joint {name!r}")


def _parse_header_value(line_text: str, key: str, file: str, line: int) -> str:
    words = line_text.split()
    key_words = key.split()
    if words[: len(key_words)] != key_words or len(words) != len(key_words) + 1:
        raise BvhError(file, line, f"expected '{key} <value>', found {line_text.strip()!r}")
    return words[-1]


def _parse_motion(
    lines: Sequence[str], first: int, num_channels: int, file: str
) -> tuple[float, FloatArray]:
    """Frame time and frames (T, C) from the lines after MOTION (0-based index ``first``)."""

    # MOTION header: "Frames: N" and "Frame Time: t" on the next non-blank lines.
    header: list[tuple[str, int]] = []
    cursor = first
    while len(header) < 2:
        if cursor >= len(lines):
            raise BvhError(file, len(lines), "truncated MOTION section: missing Frames/Frame Time")
        if lines[cursor].strip():
            header.append((lines[cursor], cursor + 1))
        cursor += 1
    (frames_text, frames_line), (time_text, time_line) = header
    count_token = _parse_header_value(frames_text, "Frames:", file, frames_line)
    if not count_token.isdigit():
        raise BvhError(file, frames_line, f"bad frame count {count_token!r}")
    num_frames = int(count_token)
    if num_frames == 0:
        raise BvhError(file, frames_line, "zero frames (Frames: 0)")
    frame_time_s = _parse_float(
        _parse_header_value(time_text, "Frame Time:", file, time_line),
        file,
        time_line,
        "Frame Time",
    )
    if frame_time_s <= 0:
        raise BvhError(file, time_line, f"Frame Time must be positive, got {frame_time_s}")
    rate = 1.0 / frame_time_s
    if abs(rate - round(rate)) < _FRAME_RATE_SNAP_REL * rate:
        frame_time_s = 1.0 / round(rate)

    frames = np.empty((num_frames, num_channels))
    k = 0
    for index in range(cursor, len(lines)):
        words = lines[index].split()
        if not words:
            continue
        line = index + 1
        if k == num_frames:
            raise BvhError(file, line, f"more frame lines than 'Frames: {num_frames}'")
        if len(words) != num_channels:
            problem = "truncated MOTION section" if len(words) < num_channels else "bad frame"
            raise BvhError(
                file,
                line,
                f"{problem}: frame {k} has {len(words)} values, expected {num_channels} "
                "(the sum of the CHANNELS counts)",
            )
        frames[k] = [_parse_float(w, file, line, f"frame {k}") for w in words]
        k += 1
    if k < num_frames:
        raise BvhError(
            file,
            len(lines) + 1,
            f"truncated MOTION section: 'Frames: {num_frames}' (line {frames_line}) but the "
            f"data ends after {k} frames",
        )
    return frame_time_s, frames


def parse_bvh(text: str, file: str = "<string>") -> BvhMotion:
    """Parse BVH text. Errors are :class:`BvhError` naming ``file``, the line and the problem."""
    lines = text.splitlines()
    tokens = _Tokens(lines, file)
    if tokens.peek() != "HIERARCHY":
        raise tokens.error("expected 'HIERARCHY' at the start of the file", line=1)
    tokens.next("HIERARCHY")
    keyword, root_line = tokens.next("ROOT")
    if keyword != "ROOT":
        raise BvhError(file, root_line, f"expected 'ROOT', found {keyword!r}")
    tree = _Hierarchy()
    _parse_joint(tokens, tree, -1, root_line)
    if tokens.peek() is not None:
        token, line = tokens.next("MOTION")
        raise BvhError(file, line, f"unexpected {token!r} after the root joint (one ROOT only)")
    if tokens.motion_line is None:
        raise BvhError(file, len(lines), "no MOTION section")
    frame_time_s, frames = _parse_motion(
        lines, tokens.motion_line, sum(len(c) for c in tree.channels), file
    )
    return BvhMotion(
        joints=tuple(tree.joints),
        parents=tuple(tree.parents),
        offsets=np.asarray(tree.offsets, dtype=np.float64).reshape(-1, 3),
        channels=tuple(tree.channels),
        frame_time_s=frame_time_s,
        frames=frames,
        end_sites=tuple(tree.end_sites),
        file=file,
        joint_lines=tuple(tree.lines),
    )


def read_bvh(path: str | Path) -> BvhMotion:
    """Read and parse a BVH file; errors name the path."""
    name = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise BvhError(name, None, f"cannot read the file: {exc.strerror or exc}") from exc
    return parse_bvh(text, file=name)


# --------------------------------------------------------------------------------------------
# Naming schemes and their Kinect v1 tables

_Row = Mapping[str, float]  # BVH joint (or "End:<joint>") -> weight; weights sum to 1


class BvhScheme(Enum):
    """The joint naming schemes `to_kinect_v1` knows."""

    CMU = "cmu"  # cgspeed 3ds-Max-friendly CMU release (131_01.bvh: LeftHip, LeftKnee, ...)
    CMU_MB = "cmu_mb"  # cgspeed MotionBuilder-friendly CMU release (LeftUpLeg, LeftLeg, ...)
    CMU_DAZ = "cmu_daz"  # cgspeed DAZ-friendly "_scaled" CMU release (hip, abdomen, lThigh...)
    BANDAI = "bandai"  # Bandai Namco Research Motion Dataset (joint_Root, Hips, UpperLeg_L...)


def _sided(rows: Mapping[str, _Row], mirror: Callable[[str], str]) -> dict[str, _Row]:
    """The rows plus, for each v1 "*Left" joint, its "*Right" twin with mirrored BVH names."""
    out = dict(rows)
    for v1, row in rows.items():
        if v1.endswith("Left"):
            out[v1.removesuffix("Left") + "Right"] = {
                _mirror_name(name, mirror): w for name, w in row.items()
            }
    return out


def _mirror_name(name: str, mirror: Callable[[str], str]) -> str:
    if name.startswith(END_SITE_PREFIX):
        return END_SITE_PREFIX + mirror(name.removeprefix(END_SITE_PREFIX))
    return mirror(name)


def _mirror_cmu(name: str) -> str:
    # "LeftHip" -> "RightHip", "LFingers" -> "RFingers"
    if name.startswith("Left"):
        return "Right" + name.removeprefix("Left")
    return "R" + name[1:] if name.startswith("L") else name


def _mirror_daz(name: str) -> str:
    return "r" + name[1:] if name.startswith("l") else name  # "lShldr" -> "rShldr"


def _mirror_bandai(name: str) -> str:
    return name.removesuffix("_L") + "_R" if name.endswith("_L") else name


_CMU_TABLE = _sided(
    {
        "HipCenter": {"Hips": 1.0},
        "Spine": {"Chest": 1.0},
        "ShoulderCenter": {"Neck": 1.0},
        "Head": {"Head": 0.5, "End:Head": 0.5},
        "ShoulderLeft": {"LeftShoulder": 1.0},
        "ElbowLeft": {"LeftElbow": 1.0},
        "WristLeft": {"LeftWrist": 1.0},
        "HandLeft": {"LFingers": 0.5, "End:LFingers": 0.5},
        "HipLeft": {"LeftHip": 1.0},
        "KneeLeft": {"LeftKnee": 1.0},
        "AnkleLeft": {"LeftAnkle": 1.0},
        "FootLeft": {"LeftToe": 1.0},
    },
    _mirror_cmu,
)

_CMU_MB_TABLE = _sided(
    {
        "HipCenter": {"Hips": 1.0},
        "Spine": {"Spine": 1.0},
        "ShoulderCenter": {"Neck1": 1.0},
        "Head": {"Head": 0.5, "End:Head": 0.5},
        "ShoulderLeft": {"LeftArm": 1.0},
        "ElbowLeft": {"LeftForeArm": 1.0},
        "WristLeft": {"LeftHand": 1.0},
        "HandLeft": {"LeftHandIndex1": 0.5, "End:LeftHandIndex1": 0.5},
        "HipLeft": {"LeftUpLeg": 1.0},
        "KneeLeft": {"LeftLeg": 1.0},
        "AnkleLeft": {"LeftFoot": 1.0},
        "FootLeft": {"LeftToeBase": 1.0},
    },
    _mirror_cmu,
)

_CMU_DAZ_TABLE = _sided(
    {
        "HipCenter": {"hip": 1.0},
        "Spine": {"abdomen": 1.0},
        "ShoulderCenter": {"neck": 1.0},
        # The head joint sits at the top of the neck; the eyes are ~6 cm up and forward.
        "Head": {"head": 0.5, "leftEye": 0.25, "rightEye": 0.25},
        "ShoulderLeft": {"lShldr": 1.0},
        "ElbowLeft": {"lForeArm": 1.0},
        "WristLeft": {"lHand": 1.0},
        "HandLeft": {"lHand": 0.5, "lMid1": 0.5},  # mid-palm: wrist to middle knuckle
        "HipLeft": {"lThigh": 1.0},
        "KneeLeft": {"lShin": 1.0},
        "AnkleLeft": {"lFoot": 1.0},
        "FootLeft": {"End:lFoot": 1.0},
    },
    _mirror_daz,
)

_BANDAI_TABLE = _sided(
    {
        "HipCenter": {"Hips": 1.0},
        "Spine": {"Spine": 1.0},
        "ShoulderCenter": {"Neck": 1.0},
        # Head sits at the skull base with a zero End Site: extend the neck by its length.
        "Head": {"Head": 2.0, "Neck": -1.0},
        "ShoulderLeft": {"UpperArm_L": 1.0},
        "ElbowLeft": {"LowerArm_L": 1.0},
        "WristLeft": {"Hand_L": 1.0},
        # No finger joints and a zero End Site: extend the forearm by 30 % past the wrist.
        "HandLeft": {"Hand_L": 1.3, "LowerArm_L": -0.3},
        "HipLeft": {"UpperLeg_L": 1.0},
        "KneeLeft": {"LowerLeg_L": 1.0},
        "AnkleLeft": {"Foot_L": 1.0},
        "FootLeft": {"Toes_L": 1.0},
    },
    _mirror_bandai,
)

SCHEME_TABLES: dict[BvhScheme, dict[str, _Row]] = {
    BvhScheme.CMU: _CMU_TABLE,
    BvhScheme.CMU_MB: _CMU_MB_TABLE,
    BvhScheme.CMU_DAZ: _CMU_DAZ_TABLE,
    BvhScheme.BANDAI: _BANDAI_TABLE,
}
"""Per scheme: Kinect v1 joint -> {BVH joint or ``"End:<joint>"``: weight} (weights sum to 1)."""


def scheme_joints(scheme: BvhScheme) -> frozenset[str]:
    """The BVH joint names a scheme's table needs (End Sites by their parent joint)."""
    names = set()
    for row in SCHEME_TABLES[scheme].values():
        for name in row:
            names.add(name.removeprefix(END_SITE_PREFIX))
    return frozenset(names)


def _missing(motion: BvhMotion, scheme: BvhScheme) -> list[str]:
    present = set(motion.joints)
    with_end = {motion.joints[p] for p, _ in motion.end_sites}
    missing = sorted(scheme_joints(scheme) - present)
    for row in SCHEME_TABLES[scheme].values():
        for name in row:
            if name.startswith(END_SITE_PREFIX):
                parent = name.removeprefix(END_SITE_PREFIX)
                if parent in present and parent not in with_end:
                    missing.append(f"End Site of {parent}")
    return sorted(set(missing))


def _root_line(motion: BvhMotion) -> int | None:
    return motion.joint_lines[0] if motion.joint_lines else None


def detect_scheme(motion: BvhMotion) -> BvhScheme:
    """The naming scheme whose joints are all present (raises BvhError when none is)."""
    missing = {scheme: _missing(motion, scheme) for scheme in BvhScheme}
    for scheme, names in missing.items():
        if not names:
            return scheme
    report = "; ".join(
        f"{scheme.name} lacks {', '.join(names)}"
        for scheme, names in sorted(missing.items(), key=lambda item: len(item[1]))
    )
    raise BvhError(
        motion.file,
        _root_line(motion),
        f"unknown joint naming scheme (known: {', '.join(s.name for s in BvhScheme)}): {report}",
    )


def _mix_matrix(motion: BvhMotion, scheme: BvhScheme) -> FloatArray:
    """Weights (20, J + E) from joint/End Site positions to the Kinect v1 joints."""
    missing = _missing(motion, scheme)
    if missing:
        raise BvhError(
            motion.file,
            _root_line(motion),
            f"missing joints for the {scheme.name} scheme: {', '.join(missing)}",
        )
    J = len(motion.joints)
    end_of = {motion.joints[p]: J + e for e, (p, _) in enumerate(motion.end_sites)}
    weights = np.zeros((KINECT_V1.num_joints, J + len(motion.end_sites)))
    table = SCHEME_TABLES[scheme]
    for v, v1 in enumerate(KINECT_V1.joints):
        for name, w in table[v1].items():
            if name.startswith(END_SITE_PREFIX):
                # A joint with several End Sites: the first one listed is used.
                column = end_of[name.removeprefix(END_SITE_PREFIX)]
            else:
                column = motion.joints.index(name)
            weights[v, column] += w
    return weights


# --------------------------------------------------------------------------------------------
# Units and conversion

UNIT_CANDIDATES_M: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "inch": 0.0254,
    "cmu": 0.0254 / 0.45,  # CMU ASF "length 0.45": one unit is 1/0.45 inch
}
"""Units `infer_units_m` chooses from (metres per file unit)."""

TYPICAL_FEMUR_M = 0.45
_FEMUR_RANGE_M = (0.25, 0.70)


def infer_units_m(femur_file_units: float, file: str = "<string>") -> float:
    """Metres per file unit: the candidate unit that makes the femur closest to 0.45 m.

    Closeness is the ratio (|log(femur_m / 0.45)|); the chosen femur must be 0.25-0.70 m,
    otherwise the units are ambiguous and BvhError asks for ``units_m``.
    """
    if not (femur_file_units > 0 and math.isfinite(femur_file_units)):
        raise BvhError(file, None, f"cannot infer units from a femur of {femur_file_units}")
    name, scale = min(
        UNIT_CANDIDATES_M.items(),
        key=lambda item: abs(math.log(femur_file_units * item[1] / TYPICAL_FEMUR_M)),
    )
    femur_m = femur_file_units * scale
    if not _FEMUR_RANGE_M[0] <= femur_m <= _FEMUR_RANGE_M[1]:
        raise BvhError(
            file,
            None,
            f"cannot infer the units: femur {femur_file_units:.4g} file units is no plausible "
            f"length in {', '.join(UNIT_CANDIDATES_M)}; pass units_m",
        )
    _log.debug("%s: femur %.4g file units -> unit %s (%.4g m)", file, femur_file_units, name, scale)
    return scale


_V1 = {name: i for i, name in enumerate(KINECT_V1.joints)}
_FEET = [_V1[n] for n in ("AnkleLeft", "FootLeft", "AnkleRight", "FootRight")]


def to_kinect_v1(
    motion: BvhMotion, scheme: BvhScheme | None = None, units_m: float | None = None
) -> tuple[FloatArray, float]:
    """Kinect v1 joints (T, 20, 3) in metres, y up, floor at y = 0, and the frame time in s.

    ``scheme`` is detected when None; ``units_m`` (metres per file unit) is inferred from
    the femur (median HipLeft/Right-KneeLeft/Right distance, see `infer_units_m`) when None.
    The whole sequence is shifted vertically so its lowest ankle/foot joint is at y = 0
    (one shift for all frames, so jumps stay jumps). Raises BvhError when the skeleton is not
    y-up (the head below the feet in most frames).
    """
    if scheme is None:
        scheme = detect_scheme(motion)
    weights = _mix_matrix(motion, scheme)
    rotations, joints = motion.global_transforms()
    ends = np.empty((motion.num_frames, len(motion.end_sites), 3))
    for e, (parent, offset) in enumerate(motion.end_sites):
        ends[:, e] = joints[:, parent] + rotations[:, parent] @ np.asarray(offset)
    sources = np.concatenate([joints, ends], axis=1)
    v1 = np.einsum("vs,tsc->tvc", weights, sources)

    if units_m is None:
        femur = np.concatenate(
            [
                np.linalg.norm(v1[:, _V1["KneeLeft"]] - v1[:, _V1["HipLeft"]], axis=-1),
                np.linalg.norm(v1[:, _V1["KneeRight"]] - v1[:, _V1["HipRight"]], axis=-1),
            ]
        )
        units_m = infer_units_m(float(np.median(femur)), motion.file)
    elif not (units_m > 0 and math.isfinite(units_m)):
        raise ValueError(f"units_m must be a positive finite number, got {units_m}")
    v1 *= units_m

    head_above_feet = v1[:, _V1["Head"], 1] > v1[:, _FEET, 1].max(axis=1)
    if np.mean(head_above_feet) <= 0.5:
        raise BvhError(
            motion.file,
            _root_line(motion),
            "the skeleton is not y-up (the head is not above the feet in most frames)",
        )
    v1[..., 1] -= v1[:, _FEET, 1].min()
    return v1, motion.frame_time_s


def resample(positions: FloatArray, frame_time_s: float, fps: float = 30.0) -> FloatArray:
    """Positions (T, J, 3) sampled every ``frame_time_s`` -> (T', J, 3) at ``fps``, by time.

    Output frame i is at t = i / fps for every t within the input's span (0 to
    (T - 1) frame_time_s), linearly interpolated between the two bracketing input frames.
    """
    positions = np.asarray(positions, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[2] != 3 or positions.shape[0] == 0:
        raise ValueError(f"positions must be (T, J, 3) with T >= 1, got {positions.shape}")
    if not (frame_time_s > 0 and math.isfinite(frame_time_s)):
        raise ValueError(f"frame_time_s must be positive, got {frame_time_s}")
    if not (fps > 0 and math.isfinite(fps)):
        raise ValueError(f"fps must be positive, got {fps}")
    T = positions.shape[0]
    span_frames = T - 1
    step_frames = 1.0 / (fps * frame_time_s)  # input frames per output frame
    count = math.floor(span_frames / step_frames + _SAMPLE_SNAP_FRAMES) + 1
    index = np.arange(count) * step_frames
    nearest = np.round(index)
    # Rounding noise (4 * 1.0000000000000002) must not turn an exact sample into a blend.
    index = np.where(np.abs(index - nearest) < _SAMPLE_SNAP_FRAMES, nearest, index)
    index = np.clip(index, 0.0, span_frames)
    lower = np.minimum(np.floor(index).astype(np.int64), max(span_frames - 1, 0))
    upper = np.minimum(lower + 1, span_frames)
    w = (index - lower)[:, None, None]
    out: FloatArray = (1.0 - w) * positions[lower] + w * positions[upper]
    return out
