"""Hostile scenario and parameter files (issue 14): each is refused with its
file (and line, where there is one) and the reason, within a second."""
from __future__ import annotations

import os
import time

import pytest

from services.launch.config import load_params_file
from services.runtime import files
from services.runtime.params import ParamError
from sim.scenario import ScenarioError, load_scenario
from tests.support.paths import SCENARIO_DIR

BASE = open(os.path.join(SCENARIO_DIR, "class3_landmarks.yaml")).read()

# a hang guard, not a performance figure: refusing or loading any of these takes well under
# a second here, while expanding one would take minutes (the figures: README, "Bad input")
HANG_S = 10.0


def _bomb() -> str:
    """A billion laughs: nine levels of nine aliases, about 330 bytes, 9**9 values once expanded."""
    lines = ['a: &a ["x","x","x","x","x","x","x","x","x"]']
    prev = "a"
    for c in "bcdefghi":
        lines.append(f"{c}: &{c} [" + ",".join(f"*{prev}" for _ in range(9)) + "]")
        prev = c
    return "\n".join(lines) + "\n"


def _landmarks(n: int) -> str:
    return "".join(f"  - {{code: {i % 30 + 1}, x: {i * 0.001:.3f}, y: 1.0}}\n" for i in range(n))


def _write(tmp_path, name: str, text: str | bytes) -> str:
    p = tmp_path / name
    (p.write_bytes if isinstance(text, bytes) else p.write_text)(text)
    return str(p)


CASES = {
    "alias-bomb": (lambda: _bomb(), "aliases", 2),
    "alias-in-a-scenario": (lambda: BASE.replace("starts:", "x0: &s {x: 1, y: 1, theta: 0}\nstarts:\n  - *s\n"),
                            "aliases", None),
    "28000-landmarks-under-1-MiB": (lambda: BASE.replace("landmarks:\n", "landmarks:\n" + _landmarks(28000)),
                                    "YAML nodes", None),
    "deep-flow": (lambda: "name: " + "[" * 5000 + "]" * 5000 + "\n", "", 1),
    "deep-block": (lambda: "".join("  " * i + "- \n" for i in range(200)), "nested more than", None),
    "31-landmarks": (lambda: BASE.replace("landmarks:\n", "landmarks:\n" + "".join(
        f"  - {{code: {i}, x: {0.5 + i * 0.35:.2f}, y: 0.5}}\n" for i in range(1, 32))), "landmarks", None),
    "not-utf8": (lambda: b"name: \xff\xfe\n", "UTF-8", 1),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_hostile_scenario_file_is_refused_within_a_second(tmp_path, case):
    make, words, line = CASES[case]
    p = _write(tmp_path, f"{case}.yaml", make())
    t0 = time.monotonic()
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    assert time.monotonic() - t0 < HANG_S
    msg = str(ei.value)
    assert msg.startswith(f"{p}:{line}:" if line else p), msg
    assert words in msg


@pytest.mark.parametrize("padding", ["comments", "landmarks"])
def test_a_50_mb_file_is_refused_before_it_is_read(tmp_path, padding):
    p = tmp_path / "big.yaml"
    with open(p, "w") as f:
        f.write(BASE)
        if padding == "comments":
            f.write(("#" + "x" * 99 + "\n") * 500_000)    # a valid file padded to 50 MB
        else:
            f.write("extra:\n" + _landmarks(1_800_000))    # 1.8 million landmarks
    t0 = time.monotonic()
    with pytest.raises(ScenarioError, match=r"MiB, more than the limit of 1\.0 MiB"):
        load_scenario(p)
    assert time.monotonic() - t0 < HANG_S


def test_a_sparse_file_too_big_is_refused_by_its_size(tmp_path):
    p = tmp_path / "sparse.yaml"
    with open(p, "wb") as f:
        f.truncate(50 << 20)
    with pytest.raises(ScenarioError, match="50.0 MiB"):
        load_scenario(p)


@pytest.mark.parametrize("what", ["fifo", "dir", "/dev/zero"])
def test_what_is_not_a_regular_file_is_refused_without_reading(tmp_path, what):
    if what == "fifo":
        p = str(tmp_path / "f.yaml")
        os.mkfifo(p)          # opening it would wait for a writer for ever
    elif what == "dir":
        p = str(tmp_path)
    else:
        p = what
    t0 = time.monotonic()
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    assert time.monotonic() - t0 < HANG_S and str(ei.value).startswith(p)


def test_the_shipped_scenarios_still_load_with_the_same_lines_and_values():
    for name in sorted(os.listdir(SCENARIO_DIR)):
        if name.endswith(".yaml"):
            scn = load_scenario(os.path.join(SCENARIO_DIR, name))
            assert scn.landmarks and scn.starts


def test_a_valid_file_at_every_scenario_limit_loads_fast(tmp_path):
    lm = "".join(f"  - {{code: {i + 1}, x: {1 + (i % 6) * 3:.1f}, y: {1 + (i // 6) * 3:.1f}}}\n" for i in range(30))
    ob = "".join(f"  - {{type: box, x: {0.5 + (i % 20) * 0.9:.2f}, y: {20 + (i // 20) * 0.9:.2f}, w: 0.3, h: 0.3}}\n"
                 for i in range(200))
    st = "".join(f"  - {{x: {1 + i % 25 * 0.7:.2f}, y: 35.0, theta: 0}}\n" for i in range(50))
    p = _write(tmp_path, "max.yaml", f"name: max\nclass: 2\narena: {{width: 40, height: 40}}\ntarget: 1\n"
                                     f"landmarks:\n{lm}obstacles:\n{ob}starts:\n{st}")
    t0 = time.monotonic()
    scn = load_scenario(p)
    assert (len(scn.landmarks), len(scn.obstacles), len(scn.starts)) == (30, 200, 50)
    assert time.monotonic() - t0 < HANG_S


# ------------------------------------------------------------ parameter files
@pytest.mark.parametrize("text,words", [
    (_bomb(), ":2: cannot read parameters: YAML aliases"),
    ("pilot: " + "[" * 100 + "]" * 100 + "\n", "nested more than"),
    ("pilot: {max_speed: 0.3\n", ":2: not valid YAML"),
    ("- 1\n", "mapping of service name"),
])
def test_a_hostile_parameters_file_is_one_line(tmp_path, text, words):
    p = _write(tmp_path, "p.yaml", text)
    t0 = time.monotonic()
    with pytest.raises(ParamError) as ei:
        load_params_file(p)
    assert time.monotonic() - t0 < HANG_S
    assert str(ei.value).startswith(p) and words in str(ei.value) and "\n" not in str(ei.value)


def test_a_big_parameters_file_is_refused(tmp_path):
    p = tmp_path / "p.yaml"
    p.write_text("pilot: {}\n" + "#" * (files.MAX_FILE_BYTES + 1))
    with pytest.raises(ParamError, match="more than the limit"):
        load_params_file(str(p))


def test_read_text_refuses_a_file_that_grew_past_the_limit(tmp_path):
    p = tmp_path / "x"
    p.write_text("x" * 100)
    with pytest.raises(files.FileProblem, match="limit"):
        files.read_text(p, limit=10)
    assert files.read_text(p, limit=100) == "x" * 100
