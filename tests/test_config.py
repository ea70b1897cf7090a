"""kinectd.config: the shipped config.toml, the generic loader and its error messages."""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np
import pytest

from kinectd.config import (
    Config,
    ConfigError,
    SensorConfig,
    SensorDriver,
    default_config_path,
    default_sensors,
    from_mapping,
    load_config,
    load_default_config,
)
from kinectd.fusion.params import (
    BlendParams,
    BoneLengthParams,
    FacingDetector,
    FacingParams,
    FusionMode,
    FusionParams,
    NormalParams,
    OneEuroParams,
    OutputFilter,
    TemporalReference,
    Weights,
)
from kinectd.geometry.camera import KINECT_V1_DEPTH, KINECT_V1_RGB, Intrinsics, is_rigid
from kinectd.validation import ParamError, check_range

SHIPPED = Path(__file__).resolve().parents[1] / "config.toml"

SENSOR_A = """
[[sensors]]
name = "a"
driver = "sim"
position_m = [0, 1, 2.5]
target_m = [0, 0.9, 0]
"""


def _load_text(tmp_path: Path, text: str) -> Config:
    path = tmp_path / "config.toml"
    path.write_text(text, encoding="utf-8")
    return load_config(path)


def _error(tmp_path: Path, text: str) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        _load_text(tmp_path, text)
    err = info.value
    assert err.file == str(tmp_path / "config.toml")
    assert str(err).startswith(f"{err.file}: ")
    return err


# --------------------------------------------------------------------------------------
# The shipped file


def test_shipped_config_equals_defaults() -> None:
    assert load_config(SHIPPED) == Config()
    assert default_config_path() == SHIPPED
    assert load_default_config() == Config()


def test_defaults_without_a_config_file(monkeypatch: pytest.MonkeyPatch) -> None:
    import kinectd.config

    monkeypatch.setattr(kinectd.config, "default_config_path", lambda: None)
    assert load_default_config() == load_config(SHIPPED)


def test_default_rig_is_four_simulated_sensors_on_a_ring() -> None:
    sensors = Config().sensors
    assert sensors == default_sensors()
    assert [s.name for s in sensors] == ["k0", "k1", "k2", "k3"]
    assert all(s.driver is SensorDriver.SIM for s in sensors)
    target = np.array([0.0, 0.9, 0.0])
    angles = []
    for s in sensors:
        m = s.calibration().world_from_sensor
        assert is_rigid(m)
        pos = m[:3, 3]
        assert pos[1] == pytest.approx(1.0)
        assert math.hypot(pos[0], pos[2]) == pytest.approx(2.5)
        axis = (target - pos) / np.linalg.norm(target - pos)
        np.testing.assert_allclose(m[:3, 2], axis, atol=1e-12)  # +z looks at the chest
        assert m[1, 1] > 0.99  # sensor up is world up
        angles.append(math.degrees(math.atan2(pos[0], pos[2])) % 360.0)
    np.testing.assert_allclose(angles, [0.0, 90.0, 180.0, 270.0], atol=1e-9)


def _documented_lines(text: str) -> list[tuple[int, str, str]]:
    """(line number, dotted key, previous line) for every key and table header."""
    out: list[tuple[int, str, str]] = []
    table = ""
    previous = ""
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        header = re.fullmatch(r"\[\[?\s*([A-Za-z0-9_.-]+)\s*\]\]?", line)
        key = re.match(r"([A-Za-z0-9_-]+)\s*=", line)
        if header:
            table = header.group(1)
            out.append((number, table, previous))
        elif key:
            out.append((number, f"{table}.{key.group(1)}" if table else key.group(1), previous))
        previous = line
    return out


def _leaf_keys(data: object, prefix: str = "") -> set[str]:
    if isinstance(data, list) and data and all(isinstance(d, dict) for d in data):
        return set().union(*(_leaf_keys(d, prefix) for d in data))
    if not isinstance(data, dict):
        return {prefix}
    keys: set[str] = set()
    for k, v in data.items():
        keys |= _leaf_keys(v, f"{prefix}.{k}" if prefix else k)
    return keys


def test_every_key_of_the_shipped_file_has_a_comment_above() -> None:
    text = SHIPPED.read_text(encoding="utf-8")
    lines = _documented_lines(text)
    undocumented = [(n, key) for n, key, prev in lines if not prev.startswith("#")]
    assert undocumented == []
    # The line scan saw every key tomllib sees (no key hidden in a multi-line value).
    scanned = {key for _, key, _ in lines}
    assert _leaf_keys(tomllib.loads(text)) <= scanned
    assert "fusion.facing.max_angle_deg" in scanned


def _field_paths(cls: type, prefix: str) -> set[str]:
    paths: set[str] = set()
    for f in dataclasses.fields(cls):
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else None
        name = f"{prefix}.{f.name}"
        paths |= _field_paths(type(default), name) if dataclasses.is_dataclass(default) else {name}
    return paths


def test_shipped_file_spells_out_every_fusion_key() -> None:
    shipped = _leaf_keys(tomllib.loads(SHIPPED.read_text(encoding="utf-8")))
    assert _field_paths(FusionParams, "fusion") <= shipped
    assert "log_level" in shipped
    assert {
        "sensors.name",
        "sensors.driver",
        "sensors.topology",
        "sensors.serial",
        "sensors.position_m",
        "sensors.target_m",
    } <= shipped


# --------------------------------------------------------------------------------------
# Unknown keys, wrong types, impossible values


@pytest.mark.parametrize(
    ("text", "key", "listed"),
    [
        ("bogus = 1\n", "bogus", "log_level"),
        ("[fusion.facing]\nmax_angel_deg = 90\n", "fusion.facing.max_angel_deg", "max_angle_deg"),
        (
            SENSOR_A + SENSOR_A.replace('"a"', '"b"') + "colour = 'red'\n",
            "sensors[1].colour",
            "position_m",
        ),
        (
            SENSOR_A + "[sensors.depth_intrinsics]\nf_px = 1\n",
            "sensors[0].depth_intrinsics.f_px",
            "fx_px",
        ),
    ],
)
def test_unknown_key_is_named_with_the_valid_keys(
    tmp_path: Path, text: str, key: str, listed: str
) -> None:
    err = _error(tmp_path, text)
    assert err.key == key
    assert err.reason == "unknown key"
    assert listed in err.expected
    assert key in str(err)


@pytest.mark.parametrize(
    ("text", "key", "expected"),
    [
        ('[fusion.weights]\nalpha = "high"\n', "fusion.weights.alpha", "a number"),
        ("[fusion.weights]\nalpha = true\n", "fusion.weights.alpha", "a number"),
        ("[fusion.normals]\nwindow_px = 7.0\n", "fusion.normals.window_px", "an integer"),
        (
            "[fusion.facing]\nface_miss_frames = false\n",
            "fusion.facing.face_miss_frames",
            "an integer",
        ),
        ("log_level = 10\n", "log_level", "a string"),
        ("fusion = 3\n", "fusion", "a table"),
        ('[sensors]\nname = "a"\n', "sensors", "an array of tables"),
        ("sensors = [1]\n", "sensors[0]", "a table"),
        (
            SENSOR_A.replace("[0, 1, 2.5]", '"0, 1, 2.5"'),
            "sensors[0].position_m",
            "an array of 3 numbers",
        ),
        (
            SENSOR_A.replace("[0, 1, 2.5]", "[0, 1]"),
            "sensors[0].position_m",
            "an array of 3 numbers",
        ),
        (SENSOR_A.replace("[0, 1, 2.5]", '[0, "1", 2.5]'), "sensors[0].position_m[1]", "a number"),
        (
            SENSOR_A + "world_from_sensor = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]\n",
            "sensors[0].world_from_sensor",
            "an array of 4 arrays of 4 numbers",
        ),
        (
            SENSOR_A + "[sensors.rgb_intrinsics]\nfx_px = 1\nfy_px = 1\ncx_px = 1\ncy_px = 1\n"
            "width_px = 640.5\nheight_px = 480\n",
            "sensors[0].rgb_intrinsics.width_px",
            "an integer",
        ),
    ],
)
def test_wrong_type_is_named(tmp_path: Path, text: str, key: str, expected: str) -> None:
    err = _error(tmp_path, text)
    assert err.key == key
    assert err.expected == expected
    assert f"{key}: expected {expected}, got " in str(err)


def test_message_format(tmp_path: Path) -> None:
    err = _error(tmp_path, "[fusion.facing]\nmax_angle_deg = 200\n")
    assert str(err) == (
        f"{tmp_path / 'config.toml'}: fusion.facing.max_angle_deg: "
        "expected a finite number > 0 and <= 180, got 200"
    )
    assert (err.key, err.expected, err.got) == (
        "fusion.facing.max_angle_deg",
        "a finite number > 0 and <= 180",
        200.0,
    )
    assert isinstance(err, ValueError)


SENSOR_MATRIX = """
[[sensors]]
name = "m"
driver = "freenect"
world_from_sensor = [[1, 0, 0, 0], [0, 1, 0, 1], [0, 0, 1, 2], [0, 0, 0, 1]]
"""


@pytest.mark.parametrize(
    ("text", "key", "expected_part"),
    [
        ("[fusion.weights]\nbeta = -0.1\n", "fusion.weights.beta", ">= 0"),
        (
            "[fusion.weights]\nalpha = 0\nbeta = 0\ngamma = 0\n",
            "fusion.weights.alpha",
            "sum is > 0",
        ),
        ("[fusion.facing]\nmax_angle_deg = 200\n", "fusion.facing.max_angle_deg", "<= 180"),
        (
            "[fusion.facing]\nmax_size_ratio = 0.5\n",
            "fusion.facing.max_size_ratio",
            "> min_size_ratio",
        ),
        ("[fusion.normals]\nwindow_px = 8\n", "fusion.normals.window_px", "odd"),
        ("[fusion.one_euro]\nmin_cutoff_hz = nan\n", "fusion.one_euro.min_cutoff_hz", "finite"),
        ('log_level = "LOUD"\n', "log_level", "'WARNING'"),
        ("sensors = []\n", "sensors", "at least one"),
        (
            SENSOR_A + SENSOR_A.replace('"a"', '"b"') + SENSOR_A,
            "sensors[2].name",
            "unique across sensors (sensors[0]",
        ),
        (SENSOR_A.replace('"a"', '"k 1"'), "sensors[0].name", "letters, digits"),
        (SENSOR_A.replace('"a"', '""'), "sensors[0].name", "non-empty"),
        (SENSOR_A + 'topology = "kinect_v3"\n', "sensors[0].topology", "'azure_kinect'"),
        (
            SENSOR_MATRIX.replace("[0, 1, 0, 1]", "[0, 2, 0, 1]"),
            "sensors[0].world_from_sensor",
            "rigid",
        ),
        (
            SENSOR_MATRIX.replace("[1, 0, 0, 0]", "[-1, 0, 0, 0]"),
            "sensors[0].world_from_sensor",
            "det +1",
        ),
        (
            SENSOR_MATRIX.replace("[0, 0, 0, 1]]", "[0, 0, 1, 1]]"),
            "sensors[0].world_from_sensor",
            "last row",
        ),
        (
            SENSOR_A + SENSOR_MATRIX.splitlines()[-1] + "\n",
            "sensors[0].world_from_sensor",
            "not both",
        ),
        ('[[sensors]]\nname = "a"\ndriver = "sim"\n', "sensors[0].position_m", "world_from_sensor"),
        (
            '[[sensors]]\nname = "a"\ndriver = "sim"\nposition_m = [0, 1, 2]\n',
            "sensors[0].target_m",
            "looks at",
        ),
        (SENSOR_A.replace("[0, 0.9, 0]", "[0, 1, 2.5]"), "sensors[0].target_m", "away from"),
        (SENSOR_A.replace("[0, 0.9, 0]", "[0, 3, 2.5]"), "sensors[0].target_m", "straight above"),
        (SENSOR_A.replace("[0, 0.9, 0]", "[0, inf, 0]"), "sensors[0].target_m", "finite"),
        (
            SENSOR_A + "[sensors.depth_intrinsics]\nfx_px = -1\nfy_px = 1\ncx_px = 1\ncy_px = 1\n"
            "width_px = 640\nheight_px = 480\n",
            "sensors[0].depth_intrinsics.fx_px",
            "> 0",
        ),
        (
            SENSOR_A + "[sensors.depth_intrinsics]\nfx_px = 1\nfy_px = 1\ncx_px = 700\ncy_px = 1\n"
            "width_px = 640\nheight_px = 480\n",
            "sensors[0].depth_intrinsics.cx_px",
            "<= 640",
        ),
    ],
)
def test_impossible_value_is_named_with_the_expected_value(
    tmp_path: Path, text: str, key: str, expected_part: str
) -> None:
    err = _error(tmp_path, text)
    assert err.key == key
    assert expected_part in err.expected
    assert f"{key}: expected {err.expected}" in str(err)


def test_missing_pose_has_no_got(tmp_path: Path) -> None:
    err = _error(tmp_path, '[[sensors]]\nname = "a"\ndriver = "sim"\n')
    assert str(err).endswith(
        "sensors[0].position_m: expected a pose: position_m and target_m, or world_from_sensor"
    )


@pytest.mark.parametrize(
    ("text", "key"),
    [
        (
            '[[sensors]]\ndriver = "sim"\nposition_m = [0, 1, 2]\ntarget_m = [0, 1, 0]\n',
            "sensors[0].name",
        ),
        (
            '[[sensors]]\nname = "a"\nposition_m = [0, 1, 2]\ntarget_m = [0, 1, 0]\n',
            "sensors[0].driver",
        ),
        (
            SENSOR_A + "[sensors.depth_intrinsics]\nfx_px = 1\nfy_px = 1\n",
            "sensors[0].depth_intrinsics.cx_px",
        ),
    ],
)
def test_missing_required_key_is_named(tmp_path: Path, text: str, key: str) -> None:
    err = _error(tmp_path, text)
    assert err.key == key
    assert err.reason == "missing key"
    assert f"{key}: missing key, expected " in str(err)
    assert "got" not in str(err)


@pytest.mark.parametrize(
    ("text", "key", "values"),
    [
        ('[fusion]\nmode = "average"\n', "fusion.mode", ["select", "blend", "solve"]),
        (
            '[fusion.facing]\ndetector = "eyes"\n',
            "fusion.facing.detector",
            ["face", "geometric", "both"],
        ),
        ('[fusion]\nfilter = "kalman"\n', "fusion.filter", ["none", "one_euro"]),
        (
            SENSOR_A.replace('"sim"', '"kinect"'),
            "sensors[0].driver",
            ["sim", "replay", "freenect", "openni2"],
        ),
        (
            SENSOR_A.replace('"sim"', "1"),
            "sensors[0].driver",
            ["sim", "replay", "freenect", "openni2"],
        ),
        (
            SENSOR_A + 'skeleton = "openpose"\n',
            "sensors[0].skeleton",
            ["driver", "blazepose", "none"],
        ),
    ],
)
def test_bad_enum_value_lists_the_valid_values(
    tmp_path: Path, text: str, key: str, values: list[str]
) -> None:
    err = _error(tmp_path, text)
    assert err.key == key
    assert err.expected == "one of " + ", ".join(repr(v) for v in values)
    assert f"{key}: expected {err.expected}, got " in str(err)


# --------------------------------------------------------------------------------------
# Files


def test_missing_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.file == str(path)
    assert info.value.key == ""
    assert str(info.value).startswith(f"{path}: cannot read the file")


def test_directory_is_not_a_config_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read the file") as info:
        load_config(tmp_path)
    assert info.value.file == str(tmp_path)


def test_toml_syntax_error_names_file_and_line(tmp_path: Path) -> None:
    path = tmp_path / "config.toml"
    path.write_text('log_level = "INFO"\n[fusion]\nmode = select\n', encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    err = info.value
    assert (err.file, err.line) == (str(path), 3)
    assert str(err).startswith(f"{path}:3: TOML syntax error")


def test_non_utf8_file_is_named(tmp_path: Path) -> None:
    path = tmp_path / "config.toml"
    path.write_bytes(b'log_level = "\xff"\n')
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert info.value.file == str(path)


# --------------------------------------------------------------------------------------
# Round trip


ROUND_TRIP = """
log_level = "DEBUG"

[fusion]
mode = "blend"
temporal_reference = "sensor"
filter = "one_euro"

[fusion.weights]
alpha = 1
beta = 0.5
gamma = 0

[fusion.facing]
detector = "geometric"
max_angle_deg = 100
hysteresis_deg = 0
face_miss_frames = 0
min_face_px = 32

[fusion.normals]
neighbours = 9
window_px = 5
occlusion_tolerance_m = 0.2

[fusion.bone_lengths]
warmup_frames = 10
profile = "actors/alice.toml"

[fusion.blend]
temperature = 0.1

[fusion.one_euro]
beta = 0.01

[[sensors]]
name = "front"
driver = "freenect"
serial = "A00362A08602047A"
position_m = [0, 1.2, 3]
target_m = [0, 1, 0]

[sensors.depth_intrinsics]
fx_px = 580
fy_px = 580.5
cx_px = 320
cy_px = 240
width_px = 640
height_px = 480

[[sensors]]
name = "side_2"
driver = "openni2"
topology = "nite"
# sensor on +x looking along -x: its +z is world -x, its +x (left) is world +z
world_from_sensor = [[0, 0, -1, 2.5], [0, 1, 0, 1], [1, 0, 0, 0], [0, 0, 0, 1]]

[sensors.rgb_intrinsics]
fx_px = 1050
fy_px = 1050
cx_px = 960
cy_px = 540
width_px = 1920
height_px = 1080
"""


def test_hand_written_config_round_trips(tmp_path: Path) -> None:
    config = _load_text(tmp_path, ROUND_TRIP)
    front = SensorConfig(
        name="front",
        driver=SensorDriver.FREENECT,
        serial="A00362A08602047A",
        position_m=(0.0, 1.2, 3.0),
        target_m=(0.0, 1.0, 0.0),
        depth_intrinsics=Intrinsics(580.0, 580.5, 320.0, 240.0, 640, 480),
    )
    side = SensorConfig(
        name="side_2",
        driver=SensorDriver.OPENNI2,
        topology="nite",
        world_from_sensor=(
            (0.0, 0.0, -1.0, 2.5),
            (0.0, 1.0, 0.0, 1.0),
            (1.0, 0.0, 0.0, 0.0),
            (0.0, 0.0, 0.0, 1.0),
        ),
        rgb_intrinsics=Intrinsics(1050.0, 1050.0, 960.0, 540.0, 1920, 1080),
    )
    expected = Config(
        fusion=FusionParams(
            mode=FusionMode.BLEND,
            weights=Weights(alpha=1.0, beta=0.5, gamma=0.0),
            temporal_reference=TemporalReference.SENSOR,
            facing=FacingParams(
                detector=FacingDetector.GEOMETRIC,
                max_angle_deg=100.0,
                hysteresis_deg=0.0,
                face_miss_frames=0,
                min_face_px=32,
            ),
            normals=NormalParams(neighbours=9, window_px=5, occlusion_tolerance_m=0.2),
            bone_lengths=BoneLengthParams(warmup_frames=10, profile="actors/alice.toml"),
            blend=BlendParams(temperature=0.1),
            filter=OutputFilter.ONE_EURO,
            one_euro=OneEuroParams(beta=0.01),
        ),
        sensors=(front, side),
        log_level="DEBUG",
    )
    assert config == expected
    # TOML integers for float keys arrive as floats.
    assert type(config.fusion.weights.alpha) is float
    assert type(config.sensors[0].position_m[0]) is float  # type: ignore[index]
    assert type(config.sensors[1].rgb_intrinsics.width_px) is int

    cal_front = config.sensors[0].calibration()
    assert cal_front.depth == Intrinsics(580.0, 580.5, 320.0, 240.0, 640, 480)
    assert cal_front.rgb == KINECT_V1_RGB
    np.testing.assert_allclose(cal_front.position_m, [0.0, 1.2, 3.0])
    cal_side = config.sensors[1].calibration()
    assert cal_side.depth == KINECT_V1_DEPTH
    np.testing.assert_array_equal(cal_side.world_from_sensor, np.array(side.world_from_sensor))


def test_sensor_config_validates_in_code_too() -> None:
    with pytest.raises(ParamError, match="not both"):
        SensorConfig(
            name="a",
            driver=SensorDriver.SIM,
            position_m=(0.0, 1.0, 2.0),
            target_m=(0.0, 1.0, 0.0),
            world_from_sensor=tuple(map(tuple, np.eye(4))),  # type: ignore[arg-type]
        )
    with pytest.raises(ParamError) as info:
        Config(sensors=(*default_sensors(), default_sensors()[1]))
    assert info.value.key == "sensors[4].name"


# --------------------------------------------------------------------------------------
# The generic loader on its own


class Colour(Enum):
    RED = "red"
    GREEN = "green"


@dataclass(frozen=True)
class Leaf:
    size: int
    ratio: float = 0.5

    def __post_init__(self) -> None:
        check_range("ratio", self.ratio, low=0.0, high=1.0)


@dataclass(frozen=True)
class Tree:
    flag: bool = False
    colour: Colour = Colour.RED
    label: str | None = None
    leaf: Leaf = field(default_factory=lambda: Leaf(1))
    leaves: list[Leaf] = field(default_factory=list)
    pair: tuple[int, str] = (0, "")
    values: tuple[float, ...] = ()


def test_from_mapping_builds_every_supported_type() -> None:
    tree = from_mapping(
        Tree,
        {
            "flag": True,
            "colour": "green",
            "label": "x",
            "leaf": {"size": 3},
            "leaves": [{"size": 1, "ratio": 1}, {"size": 2}],
            "pair": [4, "four"],
            "values": [1, 2.5],
        },
    )
    assert tree == Tree(
        True, Colour.GREEN, "x", Leaf(3), [Leaf(1, 1.0), Leaf(2)], (4, "four"), (1.0, 2.5)
    )
    assert from_mapping(Tree, {}) == Tree()
    assert from_mapping(Tree, {"label": None}).label is None


@pytest.mark.parametrize(
    ("data", "key", "expected"),
    [
        ({"flag": 1}, "flag", "true or false"),
        ({"flag": "yes"}, "flag", "true or false"),
        ({"leaf": {"size": True}}, "leaf.size", "an integer"),
        ({"leaf": {"size": 1.0}}, "leaf.size", "an integer"),
        ({"leaf": {"size": 1, "ratio": False}}, "leaf.ratio", "a number"),
        ({"label": 3}, "label", "a string"),
        ({"colour": "blue"}, "colour", "one of 'red', 'green'"),
        ({"leaves": {"size": 1}}, "leaves", "an array of tables"),
        ({"leaves": [{"size": 1}, {"ratio": 0.1}]}, "leaves[1].size", "an integer"),
        ({"leaves": [{"size": 1, "ratio": 2}]}, "leaves[0].ratio", "a finite number >= 0 and <= 1"),
        ({"pair": [1, 2]}, "pair[1]", "a string"),
        ({"pair": [1]}, "pair", "an array of 2 values"),
        ({"values": [1, "x"]}, "values[1]", "a number"),
    ],
)
def test_from_mapping_errors_name_the_dotted_path(
    data: dict[str, object], key: str, expected: str
) -> None:
    with pytest.raises(ConfigError) as info:
        from_mapping(Tree, data)
    assert (info.value.file, info.value.key, info.value.expected) == ("", key, expected)
    assert str(info.value).startswith(f"{key}: ")


def test_from_mapping_prefixes_the_given_path() -> None:
    with pytest.raises(ConfigError) as info:
        from_mapping(Leaf, {"size": 1, "ratio": 3}, "outer.leaf")
    assert info.value.key == "outer.leaf.ratio"
    with pytest.raises(ConfigError, match="missing key") as info:
        from_mapping(Leaf, {}, "outer")
    assert info.value.key == "outer.size"


def test_from_mapping_rejects_non_dataclasses_and_unsupported_types() -> None:
    @dataclass(frozen=True)
    class Odd:
        table: dict[str, int] = field(default_factory=dict)

    with pytest.raises(TypeError):
        from_mapping(int, {})
    with pytest.raises(TypeError, match="cannot build"):
        from_mapping(Odd, {"table": {"a": 1}})


def test_ring_sensors_of_four_are_the_default_rig() -> None:
    import numpy as np

    from kinectd.config import default_sensors, ring_sensors

    for a, b in zip(ring_sensors(4), default_sensors(), strict=True):
        assert a.name == b.name
        np.testing.assert_allclose(
            a.calibration().world_from_sensor, b.calibration().world_from_sensor, atol=1e-9
        )


def test_skeleton_source_defaults_to_the_driver_every_frame() -> None:
    from kinectd.config import SkeletonSource

    for sensor in Config().sensors:
        assert (sensor.skeleton, sensor.skeleton_every) == (SkeletonSource.DRIVER, 1)


def test_skeleton_blazepose_every_nth_frame_loads(tmp_path: Path) -> None:
    from kinectd.config import SkeletonSource

    text = SENSOR_A + 'skeleton = "blazepose"\nskeleton_every = 3\n'
    sensor = _load_text(tmp_path, text).sensors[0]
    assert (sensor.skeleton, sensor.skeleton_every) == (SkeletonSource.BLAZEPOSE, 3)
    none = _load_text(tmp_path, SENSOR_A + 'skeleton = "none"\n').sensors[0]
    assert none.skeleton is SkeletonSource.NONE


@pytest.mark.parametrize(
    ("extra", "expected_part", "got"),
    [
        ('skeleton = "blazepose"\nskeleton_every = 0\n', "an integer >= 1", "0"),
        ('skeleton = "blazepose"\nskeleton_every = -2\n', "an integer >= 1", "-2"),
        ('skeleton = "blazepose"\nskeleton_every = 1.5\n', "an integer", "1.5"),
        ('skeleton = "blazepose"\nskeleton_every = true\n', "an integer", "True"),
        # Only the tracker skips frames: a skip with another source is a mistake.
        ("skeleton_every = 2\n", '1 unless skeleton = "blazepose" (skeleton is "driver")', "2"),
        ('skeleton = "none"\nskeleton_every = 4\n', '(skeleton is "none")', "4"),
    ],
)
def test_bad_skeleton_every_is_named(
    tmp_path: Path, extra: str, expected_part: str, got: str
) -> None:
    err = _error(tmp_path, SENSOR_A + extra)
    assert err.key == "sensors[0].skeleton_every"
    assert expected_part in err.expected
    assert str(err).endswith(f"got {got}")


def test_skeleton_every_validates_in_code_too() -> None:
    from kinectd.config import SkeletonSource

    with pytest.raises(ParamError) as info:
        SensorConfig(
            name="a",
            driver=SensorDriver.SIM,
            position_m=(0.0, 1.0, 2.0),
            target_m=(0.0, 1.0, 0.0),
            skeleton=SkeletonSource.BLAZEPOSE,
            skeleton_every=0,
        )
    assert info.value.key == "skeleton_every"
