"""A DataFlash binary log (.bin) writer, the format ArduPilot's AP_Logger writes.

Every message is the two header bytes 0xA3 0x95, a one-byte message type and the packed little-
endian payload its format says. The log describes itself: a FMT message (type 128, "BBnNZ":
Type, Length, Name, Format, Columns) defines each type before its first use, FMT's own first;
then UNIT and MULT (the unit and multiplier characters), and FMTU per type (its UnitIds and
MultIds, one character a field). Readers (pymavlink's DFReader, MAVExplorer, Mission Planner)
need nothing else. The format characters and the units and multipliers are AP_Logger's
(libraries/AP_Logger/LogStructure.h); "c", "C", "e", "E" are integers x 100, "L" degrees x 1e7.

What a vehicle logs and when is the caller's (sitl/ardupilot_log.py, ArduCopter's messages).
Writes go through a buffered file: a plant step never waits on the disk; `flush()` hands the
buffer to the operating system (so a process killed later leaves everything up to then), and
`close()` flushes and closes. A log cut mid-message reads up to its last whole message.
"""
from __future__ import annotations

import math
import struct

HEAD = b"\xa3\x95"
FMT_TYPE = 128
BUFFER_BYTES = 1 << 16

# AP_Logger's format characters -> struct codes, and the scale an integer carries
STRUCT = {"a": "64s", "b": "b", "B": "B", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f",
          "d": "d", "n": "4s", "N": "16s", "Z": "64s", "c": "h", "C": "H", "e": "i", "E": "I",
          "L": "i", "M": "B", "q": "q", "Q": "Q"}
SCALE = {"c": 100.0, "C": 100.0, "e": 100.0, "E": 100.0, "L": 1e7}
_STRINGS = {"n": 4, "N": 16, "Z": 64}
_LIMITS = {"b": (-2**7, 2**7 - 1), "B": (0, 2**8 - 1), "M": (0, 2**8 - 1), "h": (-2**15, 2**15 - 1),
           "c": (-2**15, 2**15 - 1), "H": (0, 2**16 - 1), "C": (0, 2**16 - 1),
           "i": (-2**31, 2**31 - 1), "e": (-2**31, 2**31 - 1), "L": (-2**31, 2**31 - 1),
           "I": (0, 2**32 - 1), "E": (0, 2**32 - 1), "q": (-2**63, 2**63 - 1), "Q": (0, 2**64 - 1)}

# AP_Logger's log_Units and log_Multipliers (the ones the SITL's messages use, and a few more)
UNITS = {"-": "", "?": "UNKNOWN", "d": "deg", "k": "deg/s", "h": "degheading", "m": "m",
         "n": "m/s", "o": "m/s/s", "s": "s", "r": "rad", "E": "rad/s", "#": "instance",
         "v": "V", "A": "A", "%": "%"}
MULTS = {"-": 0.0, "?": 1.0, "2": 1e2, "1": 1e1, "0": 1e0, "A": 1e-1, "B": 1e-2, "C": 1e-3,
         "D": 1e-4, "E": 1e-5, "F": 1e-6, "G": 1e-7, "I": 1e-9}


class Format:
    """One message type: its id, name (up to 4 characters), AP_Logger format characters, labels,
    units and multipliers (a character a field, as FMTU carries them)."""

    def __init__(self, type_id, name, fmt, labels, units="", mults=""):
        labels = labels.split(",")
        if len(name) > 4 or len(fmt) > 16 or len(fmt) != len(labels):
            raise ValueError(f"DataFlash format {name}: {len(fmt)} format characters for "
                             f"{len(labels)} labels (name <= 4, format <= 16 characters)")
        if units and (len(units) != len(fmt) or len(mults) != len(fmt)):
            raise ValueError(f"DataFlash format {name}: units and multipliers need a character a field")
        self.type_id, self.name, self.fmt, self.labels = type_id, name, fmt, labels
        self.units, self.mults = units, mults
        self.struct = struct.Struct("<" + "".join(STRUCT[c] for c in fmt))
        self.length = 3 + self.struct.size   # AP_Logger's Length counts the header too
        if self.length > 255:
            raise ValueError(f"DataFlash format {name}: {self.length} bytes (at most 255)")

    def pack(self, values) -> bytes:
        if len(values) != len(self.fmt):
            raise ValueError(f"{self.name}: {len(values)} values for {len(self.fmt)} fields")
        return HEAD + bytes((self.type_id,)) + self.struct.pack(*(_raw(c, v) for c, v in zip(self.fmt, values)))


def _raw(c, v):
    """A field's value as stored: strings NUL-padded, floats as they are (NaN included), integers
    scaled (x 100 for "c"), truncated towards zero as a C cast does, and held to the type's range."""
    if c in _STRINGS:
        return v.encode()[:_STRINGS[c]] if isinstance(v, str) else bytes(v)[:_STRINGS[c]]
    if c in ("f", "d"):
        return float(v)
    v = float(v) * SCALE.get(c, 1.0)
    if not math.isfinite(v):
        raise ValueError(f"a non-finite value {v} for an integer field ({c!r})")
    lo, hi = _LIMITS[c]
    return min(max(int(v), lo), hi)


FMT = Format(FMT_TYPE, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns", "-b---", "-----")


class DataFlashWriter:
    """Writes one .bin log to `path`: define() the types (each FMT written at once, FMTU with
    it), then write(name, *values); TimeUS first in every message but FMT, as AP_Logger's."""

    def __init__(self, path, time_us=0):
        self.path = str(path)
        self._file = open(self.path, "wb", buffering=BUFFER_BYTES)
        self.formats: dict[str, Format] = {}
        self._next_id = 64          # AP_Logger numbers its own; the FMT messages say which is which
        self.bytes = 0
        self._emit(FMT.pack((FMT.type_id, FMT.length, FMT.name, FMT.fmt, ",".join(FMT.labels))))
        self._unit = self.define("UNIT", "QbZ", "TimeUS,Id,Label", "s--", "F--", fmtu=False)
        self._mult = self.define("MULT", "Qbd", "TimeUS,Id,Mult", "s--", "F--", fmtu=False)
        self._fmtu = self.define("FMTU", "QBNN", "TimeUS,FmtType,UnitIds,MultIds", "s---", "F---",
                                 fmtu=False)
        for ch, label in UNITS.items():
            self.write("UNIT", time_us, ord(ch), label)
        for ch, mult in MULTS.items():
            self.write("MULT", time_us, ord(ch), mult)
        for f in (self._unit, self._mult, self._fmtu):
            self._write_fmtu(f, time_us)

    def define(self, name, fmt, labels, units="", mults="", time_us=0, fmtu=True) -> Format:
        """A new message type: its FMT written now, and its FMTU (when it has units; UNIT, MULT
        and FMTU themselves get theirs once FMTU is defined)."""
        if name in self.formats:
            raise ValueError(f"DataFlash type {name} defined twice")
        if self._next_id == FMT_TYPE:
            self._next_id += 1
        if self._next_id > 255:
            raise ValueError("more DataFlash types than ids (255)")
        f = Format(self._next_id, name, fmt, labels, units, mults)
        self._next_id += 1
        self.formats[name] = f
        self._emit(FMT.pack((f.type_id, f.length, f.name, f.fmt, ",".join(f.labels))))
        if units and fmtu:
            self._write_fmtu(f, time_us)
        return f

    def _write_fmtu(self, f, time_us):
        if f.units:
            self.write("FMTU", time_us, f.type_id, f.units, f.mults)

    def write(self, name, *values) -> None:
        self._emit(self.formats[name].pack(values))

    def _emit(self, data: bytes) -> None:
        self._file.write(data)
        self.bytes += len(data)

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
