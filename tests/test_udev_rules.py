"""drivers/51-kinectd-kinect.rules covers every Kinect v1 USB id (a structural check: this
machine has no udev daemon to load the rules into)."""

from __future__ import annotations

import re
from pathlib import Path

RULES = Path(__file__).resolve().parents[1] / "drivers" / "51-kinectd-kinect.rules"
KINECT_V1_IDS = {"02b0", "02ad", "02ae", "02c2", "02be", "02bf", "02c3", "02bb"}
RULE = re.compile(
    r'^SUBSYSTEM=="usb", ATTR\{idVendor\}=="045e", ATTR\{idProduct\}=="([0-9a-f]{4})", '
    r'MODE="0660", GROUP="plugdev", TAG\+="uaccess"$'
)


def test_every_kinect_v1_id_has_exactly_one_rule_structural() -> None:
    lines = [ln for ln in RULES.read_text().splitlines() if ln.strip() and not ln.startswith("#")]
    ids = []
    for line in lines:
        match = RULE.match(line)
        assert match, f"not a well-formed kinectd rule: {line!r}"
        ids.append(match.group(1))
    assert sorted(ids) == sorted(KINECT_V1_IDS)
