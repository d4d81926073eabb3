"""Every code block of the README, as a newcomer types it: the Python block runs against the
installed package (and must not make the controller warn that it is unstable), each shell line
is either run (when cheap) or checked against the command line's `--help`, and the main job's
printed lines are the ones the README shows.

The commands run the binary `cargo test --release` built (target/release/flexjoint), in a
temporary folder where `scenarios/` is the repository's.
"""

import os
import pathlib
import re
import shlex
import subprocess
import sys

import pytest

flexjoint = pytest.importorskip("flexjoint", reason="install the package: pip install python/flexjoint")

REPO = pathlib.Path(__file__).resolve().parents[2]
README = REPO / "README.md"
FLEXJOINT = REPO / "target" / "release" / "flexjoint"

# Subcommands cheap enough to run as the README gives them (None: the main job, a few seconds).
CHEAP = {None, "run", "keygen", "fmu"}


def blocks(text):
    """The fenced blocks: (language, body)."""
    return re.findall(r"^```(\w*)\n(.*?)^```", text, re.M | re.S)


def readme_blocks(lang):
    return [body for kind, body in blocks(README.read_text()) if kind == lang]


def clean_env():
    env = dict(os.environ)
    env.pop("RUST_LOG", None)
    return env


@pytest.fixture
def newcomer(tmp_path):
    """A folder to run in, with the repository's scenarios where the README's paths expect them."""
    (tmp_path / "scenarios").symlink_to(REPO / "scenarios")
    return tmp_path


def run_python(code, cwd):
    return subprocess.run(
        [sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=600, env=clean_env()
    )


def test_the_readme_has_the_blocks_this_test_reads():
    kinds = [kind for kind, _ in blocks(README.read_text())]
    assert kinds.count("python") == 1, kinds
    assert kinds.count("sh") >= 3, kinds
    # Every block is of a kind this test reads: sh, python, or the main job's output (no language).
    assert set(kinds) <= {"sh", "python", ""}, kinds


def test_the_python_block_runs_and_the_controller_is_stable(newcomer):
    (code,) = readme_blocks("python")
    done = run_python(code, newcomer)
    out = done.stdout + done.stderr
    assert done.returncode == 0, out
    # fmpy runs the controller at its output interval: 1 ms, where it is stable.
    assert "unstable" not in out, out
    assert "gives more than" not in out, out
    # The animation it writes.
    assert (newcomer / "wall.gif").read_bytes()[:6] == b"GIF89a"


def test_the_check_fails_on_the_readmes_old_example(newcomer):
    """Without output_interval (the README before issue 31), fmpy doubles the 1 ms step to 8 ms
    and the controller says so: the test above would fail on it."""
    (code,) = readme_blocks("python")
    line = next(l for l in code.splitlines() if "simulate_fmu" in l)
    old = re.sub(r",\s*output_interval=[^)]*\)", ")", line)
    assert old != line, f"the README's fmpy line has no output_interval: {line}"
    done = run_python("import flexjoint, fmpy\n" + old + "\n", newcomer)
    assert "sampled motor loop of joint 2 is unstable" in done.stdout + done.stderr


def shell_lines():
    """Each command of the README's shell blocks, without its comment."""
    for body in readme_blocks("sh"):
        for line in body.splitlines():
            line = line.split(" #", 1)[0].strip()
            if line:
                yield line


def help_text(sub):
    args = [str(FLEXJOINT)] + ([sub] if sub else []) + ["--help"]
    done = subprocess.run(args, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, f"{' '.join(args)}: {done.stderr}"
    return done.stdout


@pytest.mark.parametrize("line", list(shell_lines()))
def test_every_shell_line_works(line, newcomer):
    assert FLEXJOINT.exists(), f"{FLEXJOINT} is missing: cargo build --release"
    words = shlex.split(line)
    if words[:2] == ["bash", "scripts/test.sh"]:
        script = REPO / "scripts" / "test.sh"
        assert subprocess.run(["bash", "-n", str(script)]).returncode == 0
        return
    assert words[:3] == ["cargo", "run", "--release"], f"a README command this test does not know: {line}"
    rest = words[3:]
    if rest:
        assert rest[0] == "--", line
        rest = rest[1:]
    sub = rest[0] if rest else None
    # A file the README names under ~ is made in the temporary folder instead.
    args = [str(newcomer / "home" / a[2:]) if a.startswith("~/") else a for a in rest]
    for a in rest:
        if "/" in a and not a.startswith("~"):
            assert (REPO / a).exists(), f"{line}: no {a} in the repository"
    text = help_text(sub)
    for flag in (a.split("=", 1)[0] for a in rest if a.startswith("--")):
        assert flag in text, f"{line}: `flexjoint {sub or ''} --help` has no {flag}"
    if sub not in CHEAP:
        return
    if sub == "keygen":
        pathlib.Path(args[1]).parent.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(
        [str(FLEXJOINT), "--fmu-dir", str(REPO / "fmu"), *args],
        cwd=newcomer,
        capture_output=True,
        text=True,
        timeout=600,
        env=clean_env(),
    )
    assert done.returncode == 0, f"{line}:\n{done.stdout}\n{done.stderr}"
    if sub is None:
        check_the_main_jobs_lines(done.stdout)
        assert (newcomer / "out" / "paper" / "arm.gif").exists()


def labels(text):
    """The label of each summary line: what comes before its first colon."""
    return [line.split(":", 1)[0].strip() for line in text.splitlines() if ":" in line]


def check_the_main_jobs_lines(printed):
    """The README's block of the main job's output (the one with no language) has the lines the
    main job prints, in its order."""
    shown = [body for kind, body in blocks(README.read_text()) if kind == "" and "total wall time" in body]
    assert len(shown) == 1, "the README shows the main job's output once"
    printed_lines = [l for l in printed.splitlines() if not l.startswith(("packaged ", "wrote "))]
    assert labels(shown[0]) == labels("\n".join(printed_lines)), printed
