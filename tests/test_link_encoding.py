"""PX4's wire encodings (link/encoding.py), which the companion and the SITL share, and the
autopilot dialects built on them."""
from __future__ import annotations

import re
import struct
from pathlib import Path

import pytest

from twdrone_mav.errors import LinkError
from twdrone_mav.link import encoding
from twdrone_mav.link.dialect import ArduPilot, Px4, dialect_for
from twdrone_mav.sitl import services
from twdrone_mav.sitl.modes import Mode

INT32, REAL32 = 6, 9    # MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32
REPO = Path(__file__).resolve().parent.parent


def test_px4_custom_mode_matches_px4_custom_mode_h():
    # union px4_custom_mode: reserved, reserved, main_mode, sub_mode (bytes 0..3, little-endian)
    assert encoding.px4_custom_mode(6) == 393216 == struct.unpack("<I", bytes([0, 0, 6, 0]))[0]
    land = encoding.px4_custom_mode(encoding.MAIN_AUTO, encoding.SUB_AUTO_LAND)
    assert land == struct.unpack("<I", bytes([0, 0, 4, 6]))[0] == 100925440
    assert encoding.px4_mode_of(393216) == (6, 0) and encoding.px4_mode_of(land) == (4, 6)
    assert Mode.OFFBOARD.custom_mode == 393216      # the SITL's modes use the same encoding


@pytest.mark.parametrize("value", [0, 1, 7, -1, 250, 2**31 - 1, -2**31])
def test_int32_parameters_travel_bytewise_both_ways(value):
    raw = encoding.param_to_wire(value, INT32)
    assert struct.pack("<f", raw) == struct.pack("<i", value)       # the int's four bytes
    assert encoding.param_from_wire(raw, INT32) == value
    wire = struct.unpack("<f", struct.pack("<i", value))[0]          # as a PX4 would send it
    assert encoding.param_from_wire(wire, INT32) == value


def test_int32_values_are_rounded_to_the_nearest_integer_and_real32_passes():
    assert encoding.param_from_wire(encoding.param_to_wire(6.9999995, INT32), INT32) == 7
    assert encoding.param_from_wire(encoding.param_to_wire(-1.2, INT32), INT32) == -1
    assert encoding.param_to_wire(0.25, REAL32) == 0.25 and encoding.param_from_wire(-1.0, REAL32) == -1.0
    assert encoding.param_name(b"SYS_HITL\x00\x00\x00") == "SYS_HITL" == encoding.param_name("SYS_HITL")


def test_the_sitl_speaks_the_shared_parameter_encoding():
    assert services.param_to_wire is encoding.param_to_wire
    assert services.param_from_wire is encoding.param_from_wire


def test_dialects():
    px4, apm = dialect_for("px4"), dialect_for("ardupilot")
    assert isinstance(px4, Px4) and isinstance(apm, ArduPilot)
    assert dialect_for("sitl").configure_by_default and not px4.configure_by_default
    assert px4.is_offboard(393216) and not px4.is_offboard(encoding.px4_custom_mode(4, 3))
    assert apm.is_offboard(20) and not apm.is_offboard(393216)
    assert px4.custom_mode(6, 0) == 393216 and apm.custom_mode(20, 0) == 20
    assert struct.pack("<f", px4.param_to_wire(8, INT32)) == struct.pack("<i", 8)
    assert apm.param_to_wire(8, INT32) == 8.0 and apm.param_from_wire(8.0, INT32) == 8.0   # C-cast
    with pytest.raises(LinkError, match="unknown link.autopilot 'apm'"):
        dialect_for("apm")


def test_no_autopilot_name_comparison_outside_the_dialect():
    pattern = re.compile(r"autopilot\s*[!=]=\s*[\"']")
    offenders = [f"{path.relative_to(REPO)}:{n}"
                 for folder in ("twdrone_mav", "sitl") for path in sorted((REPO / folder).rglob("*.py"))
                 if path != REPO / "twdrone_mav/link/dialect.py"
                 for n, line in enumerate(path.read_text().splitlines(), 1) if pattern.search(line)]
    assert not offenders, offenders
