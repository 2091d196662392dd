"""Fuzzing the readers of user input: CARMEN logs, bags, config files and world specs.

Each target takes a valid input, damages it (flipped, overwritten, inserted or deleted
bytes, truncation, shuffled or repeated lines) and asserts the reader either raises its
clear, one-line :class:`~pcslam.PcslamError` or returns a result in which every dropped
record is counted; never another exception, never a hang (each case runs under a time
limit). The default suite runs a few hundred cases per target, the slow suite
(``-m slow``) :data:`LONG` each. Cases are drawn deterministically (``derandomize``), so a
run is repeatable; a case that failed becomes a regression test in the reader's own tests.
"""

from __future__ import annotations

import contextlib
import gzip
import math
import shutil
import signal
import tempfile
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pcslam import ConfigError, DatasetError, WorldError
from pcslam.config import DatasetConfig, PcslamConfig, dump_config, load_config
from pcslam.datasets import CarmenDataset, open_dataset, write_bag
from pcslam.datasets import rosbag as rb
from pcslam.types import Frame, OdomSample, Scan
from pcslam.worlds import load_world_spec

#: Cases per target in the default suite and in the slow one.
FAST, LONG = 200, 10_000
#: s: a case that takes longer has hung (cases take milliseconds).
TIME_LIMIT = 20.0

REPO = Path(__file__).resolve().parents[1]


def fuzz(n: int):
    return settings(
        max_examples=n,
        deadline=None,  # the time limit below stops a hang; a slow case is not a failure
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
    )


class Hang(AssertionError):
    pass


@contextlib.contextmanager
def time_limit(seconds: float = TIME_LIMIT):
    def expire(signum, frame):
        raise Hang(f"the case ran longer than {seconds:g} s")

    old = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def clear(exc: Exception, *names: object) -> None:
    """A PcslamError as the command line prints it: one line, naming the input."""
    text = str(exc)
    assert text and "\n" not in text, text
    assert any(str(n) in text for n in names), (text, names)


# --------------------------------------------------------------------------------------
# damage
# --------------------------------------------------------------------------------------


@st.composite
def damaged(draw, seed: bytes, lines: bool = True, max_ops: int = 4) -> bytes:
    """``seed`` with 1..max_ops damages applied."""
    data = bytearray(seed)
    kinds = ["flip", "overwrite", "insert", "delete", "truncate"]
    if lines:
        kinds += ["shuffle_lines", "repeat_line", "swap_lines"]
    for _ in range(draw(st.integers(1, max_ops))):
        kind = draw(st.sampled_from(kinds))
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        if kind == "flip" and data:
            data[at] ^= 1 << draw(st.integers(0, 7))
        elif kind == "overwrite":
            blob = draw(st.binary(min_size=1, max_size=64) | st.sampled_from(INTERESTING))
            data[at : at + len(blob)] = blob
        elif kind == "insert":
            blob = draw(st.binary(min_size=1, max_size=32) | st.sampled_from(INTERESTING))
            data[at:at] = blob
        elif kind == "delete":
            del data[at : at + draw(st.integers(1, 4096))]
        elif kind == "truncate":
            del data[at:]
        else:
            rows = bytes(data).split(b"\n")
            if len(rows) < 2:
                continue
            i = draw(st.integers(0, len(rows) - 1))
            j = draw(st.integers(0, len(rows) - 1))
            if kind == "shuffle_lines":
                lo, hi = min(i, j), max(i, j) + 1
                part = rows[lo:hi]
                rows[lo:hi] = draw(st.permutations(part)) if len(part) < 64 else part[::-1]
            elif kind == "repeat_line":
                rows.insert(j, rows[i])
            else:
                rows[i], rows[j] = rows[j], rows[i]
            data = bytearray(b"\n".join(rows))
    return bytes(data)


#: Tokens that break parsers in interesting ways.
INTERESTING = [
    b"nan",
    b"inf",
    b"-inf",
    b"-1",
    b"0",
    b"1e300",
    b"-1e300",
    b"1e-320",
    b"99999999999999999999",
    b"\x00\x00\x00\x00",
    b"\xff\xff\xff\xff\xff\xff\xff\x7f",
    b"\xff\xff\xff\xff",
    b" ",
    b"\n",
    b"#",
    b"FLASER 3",
    b"ODOM",
    b"PARAM",
    b": [",
    b"{",
    b"&a [*a, *a]",
    b"!!python/object:os.system",
    b".inf",
    b".nan",
    b"null",
    b"- - -",
]


# --------------------------------------------------------------------------------------
# CARMEN logs
# --------------------------------------------------------------------------------------


def carmen_seed() -> bytes:
    lines = ["# a log", "PARAM robot_front_laser_max 50.0 0.0 host 0.0"]
    for k in range(8):
        t = 1.0 + 0.25 * k
        x = 0.1 * k
        rng = " ".join(f"{1.0 + 0.1 * ((k + i) % 5):g}" for i in range(7))
        lines.append(f"ODOM {x:g} 0 0.01 0.4 0.1 0 {t - 0.1:.6f} host {t - 0.1:.6f}")
        lines.append(f"FLASER 7 {rng} {x:g} 0 0.01 {x:g} 0 0.01 {t:.6f} host {t:.6f}")
        lines.append(f"ODOM {x:g} 0 0.01 0 0 0 0 host 0")
        lines.append(f"NEFF {k}")
    return ("\n".join(lines) + "\n").encode()


CARMEN_SEED = carmen_seed()


def carmen_lines(data: bytes) -> list[list[str]]:
    text = data.decode("utf-8", errors="replace")
    return [t for t in (line.split() for line in text.split("\n")) if t]


def check_carmen(tmp: Path, data: bytes, odometry: str, packed: bool) -> None:
    path = tmp / ("log.log.gz" if packed else "log.log")
    path.write_bytes(gzip.compress(data, mtime=0) if packed else data)
    with time_limit():
        try:
            ds = CarmenDataset(path, DatasetConfig(carmen={"odometry": odometry}))
        except DatasetError as exc:
            clear(exc, path)
            return
        frames = list(ds.frames())
    stamps = np.array([f.stamp for f in frames])
    assert len(frames) == ds.info.n_scans > 0
    assert np.all(np.isfinite(stamps)) and np.all(np.diff(stamps) > 0)
    # Every FLASER line is a frame or counted.
    logged = sum(1 for t in carmen_lines(data) if t[0] == "FLASER")
    cut = ds.skipped.get("truncated_last_line", 0)
    assert logged - cut <= ds.info.counts["FLASER"] <= logged
    assert len(frames) + ds.skipped.get("scan_outside_odometry", 0) == ds.info.counts["FLASER"]
    retimed = sum(v for k, v in ds.retimed.items() if k.startswith("scan_"))
    assert retimed <= ds.info.counts["FLASER"]
    for f in frames:
        assert np.all(np.isfinite(f.odom.pose)) and f.scan_h.ranges.size > 0


@pytest.fixture(scope="module")
def scratch():
    with tempfile.TemporaryDirectory() as tmp:
        yield Path(tmp)


CARMEN_CASES = (
    damaged(CARMEN_SEED),
    st.sampled_from(["laser", "odom"]),
    st.booleans(),
)


@fuzz(FAST)
@given(*CARMEN_CASES)
def test_fuzz_carmen_reader(scratch, data, odometry, packed):
    check_carmen(scratch, data, odometry, packed)


@pytest.mark.slow
@fuzz(LONG)
@given(*CARMEN_CASES)
def test_fuzz_carmen_reader_long(scratch, data, odometry, packed):
    check_carmen(scratch, data, odometry, packed)


@fuzz(FAST)
@given(data=damaged(gzip.compress(CARMEN_SEED, mtime=0), lines=False))
def test_fuzz_carmen_gzip_bytes(scratch, data):
    path = scratch / "raw.log.gz"
    path.write_bytes(data)
    with time_limit():
        try:
            ds = CarmenDataset(path)
        except DatasetError as exc:
            clear(exc, path)
            return
        assert len(list(ds.frames())) == ds.info.n_scans


# --------------------------------------------------------------------------------------
# bags
# --------------------------------------------------------------------------------------

N_BAG = 16
BAG_CFG = DatasetConfig()


def bag_frames() -> list[Frame]:
    frames = []
    for i in range(N_BAG):
        t = 100.0 + 0.025 * i
        ranges = (1.0 + 0.1 * np.arange(31) + i).astype(np.float32)
        scan = Scan(t, ranges, -1.5, 0.1, 1e-5, 0.025, 0.1, 30.0, "laser_h")
        vscan = Scan(t, ranges[::-1].copy(), -1.5, 0.1, 1e-5, 0.025, 0.1, 30.0, "laser_v")
        odom = OdomSample(t, np.array([0.01 * i, 0.0, 0.001 * i]))
        frames.append(Frame(t, scan, vscan, odom, OdomSample(t, odom.pose + 0.01)))
    return frames


@pytest.fixture(scope="module")
def bag_seeds(scratch):
    """The .mcap bytes and frames of a small bag as write_bag makes it (with CRCs) and
    of the same bag without CRCs (as other writers leave them)."""
    ext = {"laser_h": np.eye(4), "laser_v": np.eye(4)}
    out = {}
    for name in ("crc", "plain"):
        with pytest.MonkeyPatch.context() as mp:
            if name == "plain":
                mp.setattr(rb, "write_mcap_crcs", lambda path: None)
            path = write_bag(scratch / f"seed_{name}", bag_frames(), extrinsics=ext, cfg=BAG_CFG)
        mcap = path / f"seed_{name}.mcap"
        out[name] = (path, mcap.read_bytes(), [summary(f) for f in open_dataset(path).frames()])
    return out


def summary(f: Frame) -> tuple:
    return (
        f.stamp,
        f.scan_h.ranges.tobytes(),
        None if f.scan_v is None else f.scan_v.ranges.tobytes(),
        f.odom.pose.tobytes(),
        None if f.truth is None else f.truth.pose.tobytes(),
    )


def check_bag(bag_seeds, kind: str, data_of, direct: bool) -> None:
    path, seed, want = bag_seeds[kind]
    mcap = path / f"{path.name}.mcap"
    data = data_of(seed)
    try:
        mcap.write_bytes(data)
        target = mcap if direct else path
        with time_limit():
            try:
                ds = open_dataset(target, BAG_CFG)
                frames = list(ds.frames())
            except DatasetError as exc:
                clear(exc, path)
                return
        got = [summary(f) for f in frames]
        stamps = [g[0] for g in got]
        assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
        if kind == "crc":
            # Checksummed: damage is an error, never frames quietly changed or lost.
            assert got == want
        else:
            assert all(f.scan_h is not None and f.odom is not None for f in frames)
    finally:
        mcap.write_bytes(seed)


def bag_cases(data: st.DataObject, bag_seeds):
    kind = data.draw(st.sampled_from(["crc", "plain"]))
    seed = bag_seeds[kind][1]
    damage = data.draw(damaged(seed, lines=False))
    return kind, (lambda _: damage), data.draw(st.booleans())


@fuzz(FAST)
@given(data=st.data())
def test_fuzz_bag_reader(bag_seeds, data):
    check_bag(bag_seeds, *bag_cases(data, bag_seeds))


@pytest.mark.slow
@fuzz(LONG)
@given(data=st.data())
def test_fuzz_bag_reader_long(bag_seeds, data):
    check_bag(bag_seeds, *bag_cases(data, bag_seeds))


# --------------------------------------------------------------------------------------
# config files
# --------------------------------------------------------------------------------------

CONFIG_SEEDS = [
    dump_config(PcslamConfig(), experimental=True).encode(),
    (REPO / "configs" / "turtlebot3.yaml").read_bytes(),
    b"seed: 3\nsimulate:\n  duration: 60\nrobot:\n  max_speed: 0.5\n",
]


def check_config(tmp: Path, data: bytes) -> None:
    path = tmp / "cfg.yaml"
    path.write_bytes(data)
    with time_limit():
        try:
            cfg = load_config(path)
        except ConfigError as exc:
            clear(exc, path)
            return
        # What loads is a config that dumps and loads back the same.
        again = tmp / "again.yaml"
        again.write_text(dump_config(cfg, experimental=True))
        assert load_config(again) == cfg
    for name, value in cfg.model_dump().items():
        if isinstance(value, float):
            assert math.isfinite(value), name
    assert cfg.seed >= 0


CONFIG_CASES = st.sampled_from(CONFIG_SEEDS).flatmap(damaged)


@fuzz(FAST)
@given(data=CONFIG_CASES)
def test_fuzz_config_loader(scratch, data):
    check_config(scratch, data)


@pytest.mark.slow
@fuzz(LONG)
@given(data=CONFIG_CASES)
def test_fuzz_config_loader_long(scratch, data):
    check_config(scratch, data)


# --------------------------------------------------------------------------------------
# world specs
# --------------------------------------------------------------------------------------

SPEC_SEED = b"""description: a box room
mesh: room.ply
up: z
scale: 1.0
start: [-3.0, -1.5, 0.0]
route:
- [3.0, -1.5]
- [3.0, 1.5]
- [-3.0, 1.5]
walls:
- - [-5.0, -3.0]
  - [5.0, -3.0]
pillars: [[0.0, 0.0, 0.25]]
"""


@pytest.fixture(scope="module")
def world_dir(scratch):
    folder = scratch / "world"
    folder.mkdir()
    room = trimesh.creation.box((10.0, 6.0, 3.0))
    room.apply_translation((0.0, 0.0, 1.5))
    room.invert()
    room.export(folder / "room.ply")
    return folder


def check_world_spec(folder: Path, data: bytes) -> None:
    path = folder / "spec.yaml"
    path.write_bytes(data)
    with time_limit():
        try:
            world = load_world_spec(path, seed=0)
        except WorldError as exc:
            clear(exc, path, "world", "generator")
            return
    assert world.start.shape == (3,) and np.all(np.isfinite(world.start))
    assert world.route.ndim == 2 and world.route.shape[1] == 2 and len(world.route) >= 1
    assert np.all(np.isfinite(world.route)) and np.isfinite(world.floor_z)
    assert world.walls.shape[1:] == (2, 2) and world.pillars.shape[1:] == (3,)


SPEC_CASES = damaged(SPEC_SEED)


@fuzz(FAST)
@given(data=SPEC_CASES)
def test_fuzz_world_spec_loader(world_dir, data):
    check_world_spec(world_dir, data)


@pytest.mark.slow
@fuzz(LONG)
@given(data=SPEC_CASES)
def test_fuzz_world_spec_loader_long(world_dir, data):
    check_world_spec(world_dir, data)


def test_a_bag_whose_qos_profile_lost_a_value_is_a_clear_error(bag_seeds, tmp_path):
    """Found by the long fuzz run: a damaged channel QoS profile (a field left empty)
    made rosbags raise AttributeError on None; it is a DatasetError naming the bag."""
    path, seed, _ = bag_seeds["plain"]
    assert b"reliability: 1" in seed
    bag = tmp_path / path.name
    shutil.copytree(path, bag)
    (bag / f"{path.name}.mcap").write_bytes(seed.replace(b"reliability: 1", b"reliability:  "))
    with pytest.raises(DatasetError, match=str(bag.name)):
        open_dataset(bag)
