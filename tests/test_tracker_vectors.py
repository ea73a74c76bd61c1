"""Fixed byte vectors, written out by hand from the documented record formats, through the tracker decoders.

The emulators build their bytes with the drivers' own encoders, so a misreading both sides share would pass
every emulator test; these vectors do not come from the project's code. Sources for the layouts:

- Flock of Birds: 16-bit words sent low byte first with 7 data bits a byte, the phasing bit (0x80) on a record's
  first byte only; a word is rebuilt by dropping the phasing bit, shifting the low byte left one bit, adding the
  high byte shifted left eight, and shifting the whole left one more (``((hi << 7) | lo) << 2``, 14 significant
  bits); positions are ``word * full_scale / 32768`` inches (36 in standard, 144 in with the extended-range
  controller), angles ``word * 180 / 32768`` degrees, quaternions ``word / 32768`` in the order w, x, y, z; in
  group mode each record ends with one byte, the bird's address (a position/quaternion record is then 15
  bytes). Flock of Birds Installation and Operation Guide (Ascension, 1995-2002), "RS232 commands" and
  "Position/Quaternion" record tables, as read in vrpn/vrpn vrpn_Flock.C (``get_report``: RECORD_SIZE 15,
  the decoding steps above, POSK144 = 144 / 32768, quaternion w first) and in
  /work/shared/reference/protocols.md.
- Polhemus Liberty/Patriot binary: an 8-byte header, a 16-bit preamble ``LY`` (0x594C read little-endian,
  Patriot ``PA``), station, initiating command (``C`` continuous, ``P`` single), error (0 = none), reserved,
  then a 16-bit little-endian payload size; the payload is the output list's items in order, little-endian
  float32 (position x y z, quaternion w x y z), uint32 for timestamp (ms) and frame count, and a space byte
  for item 0. Polhemus PDI SDK PDItracker.h (``BIN_HDR_STRUCT``: preamble, station, cmd, err, reserved,
  length; ``LIBERTY_PREAMBLE 0x594C``, ``PATRIOT_PREAMBLE 0x4150``), as vendored in T-PLAY/hub; LIBERTY User
  Manual URM03PH156 Rev. H (2012) Table 2-2 "Binary Response Format" and the output list of the O command.
- Polhemus ASCII: the Fastrak's system data record, FASTRAK Manual Rev. G (2012) p. 59 "System Data Record:
  ASCII Format": record type ``0``, station number (A1), system error code (A1), then the output items,
  position 3(Sxxx.xx), quaternion (item 11) 4(Sx.xxxx), item 1 CR LF; fields are 7 characters wide, so a
  three-digit negative value touches the field before it. The Liberty's ASCII header (LIBERTY manual
  Table 2-1) has the station in 2 characters, then the command and error characters.

Each value is checked against the documented number within the format's resolution (Flock: half a 14-bit step;
Liberty binary: float32; ASCII: half the last printed digit).
"""

from __future__ import annotations

import numpy as np
import pytest
from livelaban.drivers import fob_protocol as fob
from livelaban.drivers import polhemus_protocol as ph
from livelaban.drivers import polhemus_stream as ps
from livelaban.drivers.tracker_sessions import FobSession, PolhemusSession

INCH_M = 0.0254


def _hex(text: str) -> bytes:
    return bytes.fromhex(text)


def _half_step_in(full_scale_in: float) -> float:
    return 0.5 * 4 * full_scale_in / 32768  # one step of the 14 bits sent is 4 counts of full_scale / 32768


HALF_STEP_DEG = 0.5 * 4 * 180.0 / 32768
HALF_STEP_Q = 0.5 * 4 / 32768

# Position words for (12, -3, 7.5) in at 36 in full scale: 12 * 32768 / 36 = 10922.7 -> nearest multiple of 4,
# 10924 -> 14 bits 2731 = 21 * 128 + 43 -> low 0x2b (with the phasing bit 0xab), high 0x15;
# -3 -> -2730.7 -> -2732 -> 16 bits 0xf554 -> 14 bits 15701 = 122 * 128 + 85 -> 0x55, 0x7a;
# 7.5 -> 6826.7 -> 6828 -> 1707 = 13 * 128 + 43 -> 0x2b, 0x0d.
FLOCK_POSITION_36 = "ab 15 55 7a 2b 0d"
# Angles (90, -45, 10) deg: 90 * 32768 / 180 = 16384 -> 4096 = 32 * 128 -> 0x00, 0x20; -45 -> -8192 -> 0xe000
# -> 14336 = 112 * 128 -> 0x00, 0x70; 10 -> 1820.4 -> 1820 -> 455 = 3 * 128 + 71 -> 0x47, 0x03.
FLOCK_ANGLES = "00 20 00 70 47 03"
# Quaternion (0.5, -0.5, 0.5, 0.5): 0.5 * 32768 = 16384 -> 4096 -> 0x00, 0x20; -0.5 -> -16384 -> 0xc000
# -> 12288 = 96 * 128 -> 0x00, 0x60.
FLOCK_QUATERNION = "00 20 00 60 00 20 00 20"


def test_flock_position_angles_record():
    data = _hex(FLOCK_POSITION_36 + FLOCK_ANGLES)
    rec = fob.decode_record(data, fob.FORMATS["position_angles"], range_in=36.0)
    assert rec.address is None
    assert np.abs(np.subtract(rec.position_in, (12.0, -3.0, 7.5))).max() <= _half_step_in(36.0)
    assert rec.position_in == pytest.approx((10924 * 36 / 32768, -2732 * 36 / 32768, 6828 * 36 / 32768), abs=1e-12)
    assert np.abs(np.subtract(rec.angles_deg, (90.0, -45.0, 10.0))).max() <= HALF_STEP_DEG
    assert rec.angles_deg[:2] == (90.0, -45.0)  # exact words


def test_flock_stream_decoder_and_session_give_metres_z_up():
    data = _hex(FLOCK_POSITION_36 + FLOCK_ANGLES)
    dec = fob.FobDecoder(record="position_angles", range_in=36.0)
    recs = dec.feed(data * 3)  # any split: three records back to back
    assert len(recs) == 3 and dec.counters["garbage_bytes"] == 0
    assert all(r == recs[0] for r in recs)
    session = FobSession(birds=1, record="position_angles", range_in=36.0)
    frames = session.feed(data * 2, 0.0)
    assert len(frames) == 2
    # the transmitter frame has z down; the driver turns it about x: (x, y, z) -> (x, -y, -z), in metres
    expected_m = np.array([12.0, 3.0, -7.5]) * INCH_M
    assert np.abs(frames[0].positions[0] - expected_m).max() <= _half_step_in(36.0) * INCH_M


def test_flock_group_mode_position_quaternion_record_ends_with_the_address():
    data = _hex(FLOCK_POSITION_36 + FLOCK_QUATERNION + "03")  # 15 bytes: bird 3
    assert len(data) == 15
    rec = fob.decode_record(data, fob.FORMATS["position_quaternion"], range_in=36.0, group=True)
    assert rec.address == 3
    assert np.abs(np.subtract(rec.position_in, (12.0, -3.0, 7.5))).max() <= _half_step_in(36.0)
    assert rec.quaternion == (0.5, -0.5, 0.5, 0.5)
    dec = fob.FobDecoder(record="position_quaternion", group=True, range_in=36.0, addresses=(2, 3))
    got = dec.feed(data + _hex(FLOCK_POSITION_36 + FLOCK_QUATERNION + "02"))
    assert [r.address for r in got] == [3, 2] and dec.counters["malformed"] == 0
    with pytest.raises(fob.MalformedRecord):  # without the address byte it is not a group-mode record
        fob.decode_record(data[:14], fob.FORMATS["position_quaternion"], range_in=36.0, group=True)


def test_flock_extended_range_144_in_position_record():
    # (100, -50, 0.25) in at 144 in: 22755.6 -> 22756 -> 5689 = 44 * 128 + 57 -> 0x39 (0xb9), 0x2c;
    # -11377.8 -> -11376 -> 0xd390 -> 13540 = 105 * 128 + 100 -> 0x64, 0x69; 56.9 -> 56 -> 14 -> 0x0e, 0x00.
    data = _hex("b9 2c 64 69 0e 00")
    rec = fob.decode_record(data, fob.FORMATS["position"], range_in=144.0)
    assert np.abs(np.subtract(rec.position_in, (100.0, -50.0, 0.25))).max() <= _half_step_in(144.0)
    wrong = fob.decode_record(data, fob.FORMATS["position"], range_in=36.0)
    assert wrong.position_in[0] == pytest.approx(25.0, abs=0.01)  # the scale matters: a quarter at 36 in


# Liberty binary, output list 2, 7, 8, 9, 0 (the driver's default): position 12.34, -2.5, 30 cm; quaternion
# 0.5, -0.5, 0.5, 0.5; timestamp 1500 ms; frame count 7; a space. Payload 12 + 16 + 4 + 4 + 1 = 37 = 0x25 bytes.
# float32 12.34 = 0x414570a4, -2.5 = 0xc0200000, 30.0 = 0x41f00000, 0.5 = 0x3f000000, -0.5 = 0xbf000000.
LIBERTY_HEADER = "4c 59 01 43 00 00 25 00"  # 'L' 'Y', station 1, 'C', error 0, reserved, size 37
LIBERTY_PAYLOAD = ("a4 70 45 41  00 00 20 c0  00 00 f0 41"
                   "00 00 00 3f  00 00 00 bf  00 00 00 3f  00 00 00 3f"
                   "dc 05 00 00  07 00 00 00  20")


def test_liberty_binary_record():
    data = _hex(LIBERTY_HEADER + LIBERTY_PAYLOAD)
    assert len(data) == 8 + 37
    out = ph.OutputList.make((2, 7, 8, 9, 0))
    assert out.payload_bytes == 37
    dec = ps.PolhemusDecoder(out)
    (rec,) = dec.feed(data)
    assert rec.tag == b"LY" and rec.station == 1 and rec.command == ord("C") and rec.error == 0
    assert np.abs(np.subtract(rec.position, (12.34, -2.5, 30.0))).max() <= 12.34 * 2**-23  # float32: half an ulp
    assert rec.quaternion == (0.5, -0.5, 0.5, 0.5)
    assert rec.timestamp_ms == 1500 and rec.frame_count == 7
    assert dec.counters["malformed"] == 0 and dec.counters["garbage_bytes"] == 0


def test_liberty_binary_cycle_through_the_session_and_a_patriot_tag():
    out_items = (2, 7, 8, 9)
    station2 = _hex("4c 59 02 43 00 00 25 00"  # station 2 of the same cycle: (-1, 0.5, 20) cm, same time
                    "00 00 80 bf  00 00 00 3f  00 00 a0 41"
                    "00 00 80 3f  00 00 00 00  00 00 00 00  00 00 00 00"
                    "dc 05 00 00  07 00 00 00  20")
    session = PolhemusSession(stations=2, items=out_items)
    (frame,) = session.feed(_hex(LIBERTY_HEADER + LIBERTY_PAYLOAD) + station2, 0.0)
    assert frame.index == 7 and frame.t_s == 1.5
    expected_m = np.array([[12.34, 2.5, -30.0], [-1.0, -0.5, -20.0]]) * 0.01  # cm, turned z up
    assert np.abs(frame.positions - expected_m).max() <= 1e-7
    patriot = _hex("50 41 01 50 00 00 25 00" + LIBERTY_PAYLOAD)  # 'P' 'A', answer to 'P'
    (rec,) = ps.PolhemusDecoder(ph.OutputList.make((2, 7, 8, 9, 0))).feed(patriot)
    assert rec.tag == b"PA" and rec.command == ord("P") and rec.frame_count == 7


def test_fastrak_ascii_record_line_with_touching_fields():
    # "0", station "1", error " ", position 3(Sxxx.xx), quaternion 4(Sx.xxxx), CR LF; -100.25 fills its 7
    # characters and touches the field before it
    line = b"01 -100.25  -2.50  30.00 0.5000-0.5000 0.5000 0.5000\r\n"
    out = ph.OutputList.make((2, 11, 1), model="fastrak", binary=False)
    dec = ps.PolhemusDecoder(out)
    (rec,) = dec.feed(line)
    assert rec.station == 1 and rec.error == 0
    assert np.abs(np.subtract(rec.position, (-100.25, -2.5, 30.0))).max() <= 0.005
    assert np.abs(np.subtract(rec.quaternion, (0.5, -0.5, 0.5, 0.5))).max() <= 0.00005
    assert dec.counters["malformed"] == 0


def test_liberty_ascii_record_line():
    # station " 1" (2 characters), command 'C', error ' ', then position (3 decimals) and quaternion (4)
    line = b" 1C   12.340   -2.500   30.000   0.5000  -0.5000   0.5000   0.5000\r\n"
    out = ph.OutputList.make((2, 7, 1), binary=False)
    (rec,) = ps.PolhemusDecoder(out).feed(line)
    assert rec.station == 1 and rec.command == ord("C") and rec.error == 0
    assert np.abs(np.subtract(rec.position, (12.34, -2.5, 30.0))).max() <= 0.0005
    assert np.abs(np.subtract(rec.quaternion, (0.5, -0.5, 0.5, 0.5))).max() <= 0.00005
