"""The drivers' contract: one suite of checks (river's `checks` as the model) run over every driver scheme.

Every case is a real source: replay of each recorded format (C3D, TRC, QTM TSV, BVH, ASF/AMC), NatNet from the
captured Motive session over loopback (`natnet_peer.MotivePeer`), QTM from the RT test server, OSC (VMC and the
markers form) from a UDP socket, the serial trackers through a socat pty pair, USB through the pyusb test
backend of `emulators.py`. A check takes a case and asserts one promise of `drivers/base.py`'s `Driver`:

- `opens_from_its_url`: `open_driver(url)` gives the class the scheme's entry point names;
- `streams_describe_frames`: every frame's performer is in `streams`, its positions float32 of the shape its
  `StreamInfo` names;
- `silent_read_returns_none`: `read(timeout)` on a source that sends nothing returns None after about the
  timeout, never hangs;
- `counters_hold_dropped_and_malformed`: the counters are whole numbers >= 0 with those keys (and ``frames``);
- `close_twice`: `close()` a second time is fine;
- `nan_markers_come_through_as_nan`: an occluded or missing marker is a NaN row, not an error or a skip;
- `reopened_replay_is_identical` (replays): a re-opened replay gives the same frames, bit for bit.
"""

import dataclasses
import math
import shutil
import socket
import time
from pathlib import Path

import numpy as np
import pytest
import qtm_server as srv
from drivertools import read_frames
from livelaban.drivers import natnet_decode as nd
from livelaban.drivers import natnet_encode as ne
from livelaban.drivers import natnet_messages as nm
from livelaban.drivers.base import Driver, driver_class, open_driver, parse_url
from livelaban.drivers.formats.c3d import read_c3d
from livelaban.drivers.formats.tsv import write_tsv
from natnet_peer import MotivePeer, capture_frames, need_traffic
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from livelaban.capture.frame import Frame

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
V3 = nm.Version(3, 0)


def _need(path: Path) -> Path:
    if not path.is_file():
        pytest.skip(f"shared data file {path} is absent")
    return path


# ------------------------------------------------------------------------------------------------- the cases


class Case:
    """One driver scheme on a real source. `open()` starts the source and opens the driver from `url()`;
    `play()` makes the source send its frames (at least `n_frames`, an occluded marker among them when `nan`);
    `silence()` makes it send nothing more; `stop()` ends the source."""

    nan = True
    n_frames = 20

    def __init__(self, tmp_path: Path) -> None:
        self.tmp_path = tmp_path

    def url(self) -> str:
        raise NotImplementedError

    def open(self) -> Driver:
        return open_driver(self.url())

    def play(self) -> None:
        pass

    def silence(self) -> None:
        pass

    def stop(self) -> None:
        pass


class ReplayCase(Case):
    """A recorded file, replayed as fast as it is read (or very slowly, for the silent check)."""

    def __init__(self, tmp_path: Path, make, nan: bool, query: str = "") -> None:
        super().__init__(tmp_path)
        self.make, self.nan, self.query, self.speed = make, nan, query, 0.0
        self.path: Path | None = None

    def url(self) -> str:
        self.path = self.path or self.make(self.tmp_path)
        return f"replay:{self.path}?speed={self.speed:g}{self.query}"

    def silence(self) -> None:
        raise NotImplementedError("a replay is made silent by its speed: see `open_silent`")


def _shared(rel: str):
    return lambda tmp: _need(DATA / rel)


def _tsv_with_gaps(tmp: Path) -> Path:
    path = tmp / "racing.tsv"
    write_tsv(path, read_c3d(_need(DATA / "c3d" / "ktk_kinematics_racing_full.c3d")))
    return path


def _trc_with_a_gap(tmp: Path) -> Path:
    """The shared TRC (which has no gap) with marker 1 blanked in its third row: a gap as TRC writes one."""
    lines = _need(DATA / "trc" / "pyomeca_markers.trc").read_text().splitlines(keepends=True)
    rows = [k for k, line in enumerate(lines) if line[:1].isdigit()]
    cells = lines[rows[2]].split(",")
    cells[2:5] = ["", "", ""]
    lines[rows[2]] = ",".join(cells)
    path = tmp / "gap.trc"
    path.write_text("".join(lines))
    return path


class NatNetCase(Case):
    """Motive's captured session over loopback, unicast; frame 10 re-encoded with its marker 2 occluded."""

    n_frames = 518

    def __init__(self, tmp_path: Path) -> None:
        super().__init__(tmp_path)
        self.capture = need_traffic()
        self.peer = MotivePeer(self.capture)
        self.packets = capture_frames(self.capture)
        frame = nd.decode(self.packets[10], V3)
        records = frame.labeled_markers.records.copy()
        records["params"][1] |= nm.OCCLUDED
        self.packets[10] = ne.encode_frame(dataclasses.replace(frame, labeled_markers=nm.Markers(records)), V3)

    def url(self) -> str:
        return f"natnet://127.0.0.1:{self.peer.port}?mode=unicast&data_port=0"

    def play(self) -> None:
        self.peer.send_in_background(self.packets, rate_hz=2000.0)

    def stop(self) -> None:
        self.peer.stop()


class QtmCase(Case):
    """The QTM RT test server streaming a scripted take over TCP; its script holds missing markers (NaN)."""

    def __init__(self, tmp_path: Path) -> None:
        super().__init__(tmp_path)
        self.script = srv.make_script(n_frames=self.n_frames, n_markers=4)
        self.server = srv.QtmTestServer(self.script)

    def url(self) -> str:
        return f"qtm://127.0.0.1:{self.server.port}?transport=tcp"

    def stop(self) -> None:
        self.server.close()


def _msg(address: str, *args):
    b = OscMessageBuilder(address)
    for a in args:
        b.add_arg(a)
    return b.build()


def _bundle(*contents) -> bytes:
    b = OscBundleBuilder(IMMEDIATELY)
    for c in contents:
        b.add_content(c)
    return b.build().dgram


class OscCase(Case):
    """UDP datagrams to the driver's socket: VMC bundles (bones, OK, T) or the markers form."""

    def __init__(self, tmp_path: Path, form: str) -> None:
        super().__init__(tmp_path)
        self.form = form
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.drv = None

    def url(self) -> str:
        return f"osc://127.0.0.1:0?format={self.form}&performer=p"

    def open(self) -> Driver:
        self.drv = super().open()
        return self.drv

    def datagrams(self) -> list[bytes]:
        out = []
        for k in range(self.n_frames):
            x = 0.01 * k
            if self.form == "vmc":  # bones not sent (all but Hips and Spine, Spine in frame 5) are NaN
                bones = [_msg("/VMC/Ext/Bone/Pos", "Hips", x, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)]
                if k != 5:
                    bones.append(_msg("/VMC/Ext/Bone/Pos", "Spine", 0.0, 0.2, 0.0, 0.0, 0.0, 0.0, 1.0))
                out.append(_bundle(*bones, _msg("/VMC/Ext/OK", 1), _msg("/VMC/Ext/T", 0.05 * k)))
            else:  # marker B absent from frame 5: occluded
                marks = [_msg("/livelaban/marker", "p", "A", x, 1.0, 0.0)]
                if k != 5:
                    marks.append(_msg("/livelaban/marker", "p", "B", x, 1.5, 0.0))
                out.append(_bundle(*marks, _msg("/livelaban/frame", "p", k, 0.05 * k)))
        return out

    def play(self) -> None:
        for d in self.datagrams():
            self.sock.sendto(d, ("127.0.0.1", self.drv.address[1]))
            time.sleep(0.001)

    def stop(self) -> None:
        self.sock.close()


class SerialCase(Case):
    """A Flock of Birds emulator (two birds) on the device end of a socat pty pair; one record cut short."""

    def __init__(self, tmp_path: Path) -> None:
        super().__init__(tmp_path)
        if shutil.which("socat") is None:
            pytest.skip("socat is not installed (apt-get install socat)")
        from emulators import FlockCore, PtyPair, SerialEmulator

        self.core = FlockCore(birds=2, rate_hz=200.0)
        self.pair = PtyPair()
        self.emu = SerialEmulator(self.core, self.pair.device_path)
        self.emu.start()

    def url(self) -> str:
        return f"serial://{self.pair.driver_path}?device=fob&birds=2&settle_ms=20&init_ms=500"

    n_frames = 80

    def play(self) -> None:
        self.core.truncate_next(7)  # bird 1's next record loses its last bytes: its row is NaN in that frame

    def silence(self) -> None:
        self.core.silent = True

    def stop(self) -> None:
        self.emu.stop()
        self.pair.close()


class UsbCase(Case):
    """A trakSTAR (Flock commands, two sensors) behind pyusb's test backend; one record cut short."""

    def __init__(self, tmp_path: Path) -> None:
        super().__init__(tmp_path)
        from emulators import FlockCore, TrackerUsbBackend

        self.core = FlockCore(birds=2, rate_hz=100.0)
        self.backend = TrackerUsbBackend(self.core, "trakstar", max_packet=512)

    def url(self) -> str:
        return "usb://trakstar?birds=2&settle_ms=10&init_ms=300"

    def open(self) -> Driver:
        scheme, target, given = parse_url(self.url())  # as open_driver, with the test backend passed along
        cls = driver_class(scheme)
        return cls(target, backend=self.backend, **cls.parse_options(given))

    n_frames = 60

    def play(self) -> None:
        self.core.truncate_next(7)

    def silence(self) -> None:
        self.core.silent = True


REPLAYS = {
    "replay-c3d": (_shared("c3d/pyomeca_markers_analogs.c3d"), True, ""),
    "replay-c3d-bts": (_shared("c3d/ktk_c3d_sample_BTS.c3d"), True, ""),
    "replay-trc": (_trc_with_a_gap, True, ""),
    "replay-tsv": (_tsv_with_gaps, True, ""),
    "replay-bvh": (_shared("bvh/bvhpython_test_mocapbank.bvh"), False, ""),
    "replay-amc": (_shared("cmu86/86_01.amc"), False, f"&skeleton={DATA / 'cmu86' / '86.asf'}&end_s=1"),
}
LIVE = {
    "natnet": NatNetCase,
    "qtm": QtmCase,
    "osc-vmc": lambda tmp: OscCase(tmp, "vmc"),
    "osc-markers": lambda tmp: OscCase(tmp, "markers"),
    "serial": SerialCase,
    "usb": UsbCase,
}
CASES = sorted(REPLAYS) + sorted(LIVE)


@pytest.fixture(params=CASES)
def case(request, tmp_path):
    if request.param in REPLAYS:
        c = ReplayCase(tmp_path, *REPLAYS[request.param])
    else:
        c = LIVE[request.param](tmp_path)
    yield c
    c.stop()


def _frames(case: Case, drv: Driver) -> list[Frame]:
    """The frames of one play of the case's source (a whole replay; the live sources' scripted frames)."""
    if isinstance(case, ReplayCase):
        return list(drv)
    case.play()
    frames = read_frames(drv, case.n_frames, timeout_s=15.0)
    assert len(frames) >= min(case.n_frames, 10), f"{len(frames)} frames; counters {drv.counters}"
    return frames


def _open_silent(case: Case) -> Driver:
    """The driver on a source that sends nothing more: a replay so slow that its second frame is minutes away,
    a live source told to stop (or never started), its queue drained."""
    if isinstance(case, ReplayCase):
        case.speed = 1e-4
    drv = case.open()
    if not isinstance(case, (ReplayCase, NatNetCase, OscCase)):
        read_frames(drv, 3, timeout_s=5.0)  # it runs before it is silenced
    if not isinstance(case, (ReplayCase, NatNetCase, OscCase, QtmCase)):
        case.silence()
    if isinstance(case, QtmCase):  # the server sends its whole script, then has no more data
        read_frames(drv, case.n_frames, timeout_s=5.0)
    for _ in range(10_000):
        if drv.read(0.0) is None:
            break
    return drv


# ------------------------------------------------------------------------------------------------ the checks


def check_opens_from_its_url(case: Case) -> None:
    with case.open() as drv:
        scheme = parse_url(case.url())[0]
        assert type(drv) is driver_class(scheme) and drv.scheme == scheme


def check_streams_describe_frames(case: Case) -> None:
    with case.open() as drv:
        frames = _frames(case, drv)
        assert frames
        for f in frames:
            assert isinstance(f, Frame) and f.performer in drv.streams, (f.performer, sorted(drv.streams))
            info = drv.streams[f.performer]
            assert f.positions.dtype == np.float32 and f.positions.shape == (len(info.marker_names), 3)
            assert not np.isinf(f.positions).any()
            assert math.isfinite(info.rate_hz) and info.rate_hz >= 0  # 0: the source states none
            assert info.up_axis in ("x", "y", "z")
            assert math.isfinite(f.t_s) and math.isfinite(f.recv_s)


def check_silent_read_returns_none(case: Case) -> None:
    with _open_silent(case) as drv:
        t0 = time.monotonic()
        assert drv.read(0.3) is None
        waited = time.monotonic() - t0
        assert 0.25 <= waited < 3.0, f"read(0.3) on a silent source took {waited:.3f} s"


def check_counters_hold_dropped_and_malformed(case: Case) -> None:
    with case.open() as drv:
        frames = _frames(case, drv)
        c = drv.counters
        assert {"frames", "dropped", "malformed"} <= set(c), sorted(c)
        assert all(isinstance(v, int) and v >= 0 for v in c.values()), c
        assert c["frames"] >= len(frames)


def check_close_twice(case: Case) -> None:
    drv = case.open()
    drv.close()
    drv.close()


def check_nan_markers_come_through_as_nan(case: Case) -> None:
    if not case.nan:
        pytest.skip("this format has no occlusion: every joint is computed from the skeleton")
    with case.open() as drv:
        frames = _frames(case, drv)
        nan_rows = [f for f in frames if np.isnan(f.positions).all(axis=1).any()]
        assert nan_rows, "no frame holds the occluded marker as a NaN row"
        for f in nan_rows:  # a marker is wholly NaN or wholly a number, never half
            assert np.array_equal(np.isnan(f.positions).any(axis=1), np.isnan(f.positions).all(axis=1))


def check_reopened_replay_is_identical(case: Case) -> None:
    if not isinstance(case, ReplayCase):
        pytest.skip("a live source does not repeat itself")
    with case.open() as drv:
        first = list(drv)
    with case.open() as drv:
        again = list(drv)
    assert len(first) == len(again) > 0
    for a, b in zip(first, again):
        assert (a.performer, a.index, a.t_s) == (b.performer, b.index, b.t_s)
        np.testing.assert_array_equal(a.positions, b.positions)


CHECKS = [
    check_opens_from_its_url,
    check_streams_describe_frames,
    check_silent_read_returns_none,
    check_counters_hold_dropped_and_malformed,
    check_close_twice,
    check_nan_markers_come_through_as_nan,
    check_reopened_replay_is_identical,
]


@pytest.mark.parametrize("check", CHECKS, ids=lambda c: c.__name__.removeprefix("check_"))
def test_driver_contract(case, check):
    check(case)


def test_every_installed_scheme_has_a_case():
    from livelaban.drivers.base import installed_drivers

    covered = {parse_url(c)[0] for c in ("replay:x", "natnet:x", "qtm:x", "osc:x", "serial:x", "usb:x")}
    assert set(installed_drivers()) <= covered
    assert {name.split("-")[0] for name in CASES} == covered
