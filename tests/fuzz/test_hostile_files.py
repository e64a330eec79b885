"""The hostile corpus (tests/fuzz/hostile/): every file through its entry point, in process.

Each file's first line is ``# expect: TEXT``: the entry point must refuse it with a non-zero
exit, no traceback, every stderr line naming the file, and TEXT somewhere in what it says.
Cases too large to keep in the repository (a 10 MB file) or that need a file system shape
(token file modes, FIFOs, map files) are made here in ``tmp_path``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from onboard.cli import EXIT_CONFIG
from onboard.cli import main as onboard_main
from onboard.config import MAX_PROBLEMS
from simbackend.cli import main as sim_main

HOSTILE = Path(__file__).with_name("hostile")
CONFIGS = sorted((HOSTILE / "config").iterdir())
SCENES = sorted((HOSTILE / "scene").iterdir())
LOGS = sorted((HOSTILE / "log").iterdir())
GOOD_TOKEN = "k7Qv3XbZ0pL9sWmE2rTyUi8o"


def expected(path: Path) -> str:
    first = path.read_bytes().split(b"\n", 1)[0].decode("ascii")
    assert first.startswith("# expect: "), path
    return first.removeprefix("# expect: ")


def assert_refused(err: str, path: Path | str, text: str) -> None:
    assert "Traceback" not in err, err
    lines = err.strip().splitlines()
    assert lines, "no error printed"
    assert len(lines) <= MAX_PROBLEMS + 1, len(lines)
    assert all(str(path) in line or line.startswith("...") for line in lines), err
    assert text in err, (text, err)


@pytest.fixture(autouse=True)
def _no_overrides(monkeypatch: pytest.MonkeyPatch) -> None:
    for key in list(os.environ):
        if key.upper().startswith("SNAKE_ONBOARD"):
            monkeypatch.delenv(key)


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_check_config_refuses_each_hostile_config_in_lines_naming_it(
    path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert onboard_main(["check-config", "--no-files", str(path)]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    assert_refused(captured.err, path, expected(path))


@pytest.mark.parametrize("path", CONFIGS[:6], ids=lambda p: p.name)
def test_run_refuses_the_same_configs_before_starting(
    path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert onboard_main(["run", "--config", str(path)]) == EXIT_CONFIG
    assert_refused(capsys.readouterr().err, path, expected(path))


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.name)
def test_snake_sim_refuses_each_hostile_scene_before_any_mission(
    path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert sim_main(["run", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert_refused(captured.err, path, expected(path))
    assert sim_main(["suite", str(path), "--out", "/nonexistent/never-written"]) == 2
    assert_refused(capsys.readouterr().err, path, expected(path))


@pytest.mark.parametrize("path", LOGS, ids=lambda p: p.name)
def test_slam_replay_refuses_each_hostile_log(
    path: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fmt = "mines" if path.suffix == ".dat" else "carmen"
    argv = ["slam-replay", str(path), "--format", fmt, "--odometry"]
    argv += ["--map-out", str(tmp_path / "m.yaml"), "--trajectory-out", str(tmp_path / "t.csv")]
    assert onboard_main(argv) == 1
    captured = capsys.readouterr()
    assert_refused(captured.err, path, expected(path))
    assert not (tmp_path / "m.yaml").exists()


def test_a_10_mb_config_of_unknown_keys_is_refused_without_reading_it(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "big.toml"
    with path.open("w", encoding="ascii") as f:
        for i in range(700_000):
            f.write(f"k{i} = {i}\n")
    assert path.stat().st_size > 10_000_000
    assert onboard_main(["check-config", str(path)]) == 1
    err = capsys.readouterr().err
    assert_refused(err, path, "byte limit")
    assert len(err.splitlines()) == 1


def test_many_problems_are_capped(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "many.toml"
    path.write_text("".join(f"k{i} = {i}\n" for i in range(5000)), encoding="ascii")
    assert onboard_main(["check-config", "--no-files", str(path)]) == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == MAX_PROBLEMS + 1
    assert lines[-1] == f"... and {5000 - MAX_PROBLEMS} more problem(s)"


# ----- what check-config opens: the token file and the map file ---------------------------------


def _config(tmp_path: Path, token: Path, extra: str = "") -> Path:
    path = tmp_path / "config.toml"
    path.write_text(f'{extra}\n[uplink]\ntoken_file = "{token}"\n', encoding="utf-8")
    return path


def _token(tmp_path: Path, content: bytes, mode: int = 0o600) -> Path:
    token = tmp_path / "token"
    token.write_bytes(content)
    token.chmod(mode)
    return token


def test_a_good_token_file_passes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    token = _token(tmp_path, f"# the uplink\n{GOOD_TOKEN}\n".encode())
    path = _config(tmp_path, token)
    assert onboard_main(["check-config", str(path)]) == 0, capsys.readouterr().err


@pytest.mark.parametrize(
    ("content", "mode", "text"),
    [
        (b"x\n", 0o600, "minimum is 16"),
        (b"short-token\n", 0o600, "minimum is 16"),
        (f"{GOOD_TOKEN}\n".encode(), 0o644, "chmod 600"),
        (f"{GOOD_TOKEN}\n".encode(), 0o640, "chmod 600"),
        (b"", 0o600, "holds no token"),
        (b"# only a comment\n\n", 0o600, "holds no token"),
        (b"\xff" * 20 + b"\n", 0o600, "not UTF-8"),
        ("tökentökentökentöken\n".encode(), 0o600, "printable ASCII"),
        (b"token with spaces in it\n", 0o600, "printable ASCII"),
        (b"abcdefgh\x01ijklmnopqr\n", 0o600, "printable ASCII"),
        (b"a" * 70_000, 0o600, "byte limit"),
    ],
)
def test_check_config_refuses_a_bad_token_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes, mode: int, text: str
) -> None:
    path = _config(tmp_path, _token(tmp_path, content, mode))
    assert onboard_main(["check-config", str(path)]) == 1
    err = capsys.readouterr().err
    assert_refused(err, path, text)
    assert "uplink.token_file" in err
    # run refuses it too, before the service starts
    assert onboard_main(["run", "--config", str(path)]) == EXIT_CONFIG
    assert_refused(capsys.readouterr().err, path, text)


@pytest.mark.parametrize("kind", ["missing", "directory", "fifo"])
def test_check_config_refuses_a_token_path_that_is_no_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    token = tmp_path / "token"
    if kind == "directory":
        token.mkdir()
    elif kind == "fifo":
        os.mkfifo(token, 0o600)  # opening it would wait for a writer: never opened
    path = _config(tmp_path, token)
    assert onboard_main(["check-config", str(path)]) == 1
    text = "No such file" if kind == "missing" else "not a regular file"
    assert_refused(capsys.readouterr().err, path, text)


def _map_files(tmp_path: Path, yaml: str, pgm: bytes | None) -> Path:
    (tmp_path / "map.yaml").write_text(yaml, encoding="utf-8")
    if pgm is not None:
        (tmp_path / "map.pgm").write_bytes(pgm)
    return tmp_path / "map.yaml"


_YAML = "image: map.pgm\nresolution: {res}\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
_YAML += "occupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n"


@pytest.mark.parametrize(
    ("yaml", "pgm", "text"),
    [
        (None, None, "cannot read"),
        ("\x00\x01garbage: [", None, "map"),
        ("just: words\n", None, "map"),
        (_YAML.format(res=0.05), None, "cannot read the map image"),
        (_YAML.format(res=0.05), b"P5\n10 10\n255\n" + b"\x00" * 7, "map"),
        (_YAML.format(res=0.05), b"P5\n100000 100000\n255\n", "map"),
        (_YAML.format(res=0.05), b"not a pgm at all" * 10, "map"),
        (_YAML.format(res="nan"), b"P5\n2 2\n255\n" + b"\xfe" * 4, "map"),
        (_YAML.format(res=-1), b"P5\n2 2\n255\n" + b"\xfe" * 4, "map"),
        (_YAML.format(res=0.04), b"P5\n4 4\n255\n" + b"\xfe" * 16, "does not divide"),
        (_YAML.format(res=1.0), b"P5\n500 500\n255\n" + b"\xfe" * 250_000, "map_max_size_m"),
    ],
)
def test_check_config_refuses_a_map_file_run_could_not_use(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], yaml: str | None, pgm: bytes | None,
    text: str,
) -> None:  # fmt: skip
    map_path = tmp_path / "none.yaml" if yaml is None else _map_files(tmp_path, yaml, pgm)
    token = _token(tmp_path, f"{GOOD_TOKEN}\n".encode())
    path = _config(tmp_path, token, f'slam_map_file = "{map_path}"')
    assert onboard_main(["check-config", str(path)]) == 1
    err = capsys.readouterr().err
    assert_refused(err, path, text)
    assert "slam_map_file" in err


def test_a_good_map_file_passes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    map_path = _map_files(tmp_path, _YAML.format(res=0.05), b"P5\n40 20\n255\n" + b"\xfe" * 800)
    token = _token(tmp_path, f"{GOOD_TOKEN}\n".encode())
    path = _config(tmp_path, token, f'slam_map_file = "{map_path}"')
    assert onboard_main(["check-config", str(path)]) == 0, capsys.readouterr().err


def test_the_installed_entry_points_print_no_traceback(tmp_path: Path) -> None:
    """A few of the corpus through real processes (exit status and stderr as a user sees)."""
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[2]))
    cases = [
        (["-m", "onboard.cli", "check-config", str(HOSTILE / "config" / "deep_array.toml")], 1),
        (["-m", "onboard.cli", "check-config", str(HOSTILE / "config" / "not_utf8.toml")], 1),
        (["-m", "onboard.cli", "slam-replay", "x.log", "--format", "carmen", "--map-out",
          "m.yaml", "--trajectory-out", "t.csv", "--resolution", "1e-6"], 2),
        (["-m", "simbackend.cli", "run", str(HOSTILE / "scene" / "nan_obstacle_centre.toml")], 2),
        (["-m", "simbackend.cli", "run", "--time-limit", "inf"], 2),
        (["-m", "hostlink.cli", "--timeout", "nan", "status"], 2),
    ]  # fmt: skip
    for args, code in cases:
        proc = subprocess.run(
            [sys.executable, *args],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
            env=env,
            cwd=tmp_path,
        )
        assert proc.returncode == code, (args, proc.stderr)
        assert "Traceback" not in proc.stderr, proc.stderr
        assert proc.stderr.strip(), args


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--seed", "-1"],
        ["run", "--seed", "4294967296"],
        ["run", "--port", "70000"],
        ["run", "--time-limit", "inf"],
        ["run", "--time-limit", "0"],
        ["run", "--time-limit", "1e300"],
        ["suite", "--jobs", "0"],
        ["sweep", "x.toml", "--jobs", "-3"],
        ["run", "no-such-scene"],
        ["run", "a\x00b"],
    ],
)
def test_snake_sim_refuses_bad_arguments_in_one_line(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    try:
        code = sim_main(argv)
    except SystemExit as exc:  # argparse's usage error, as the entry point exits with it
        code = int(exc.code or 0)
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err, err


@pytest.mark.parametrize(("content", "mode"), [(b"x\n", 0o600), (GOOD_TOKEN.encode(), 0o644)])
def test_snake_sim_holds_its_token_file_to_the_robots_rules(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes, mode: int
) -> None:
    token = _token(tmp_path, content, mode)
    assert sim_main(["run", "open", "--token-file", str(token)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--token-file" in err and str(token) in err, err


@pytest.mark.parametrize("kind", ["missing", "garbage"])
def test_check_config_refuses_tls_files_the_uplink_could_not_load(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    if kind == "garbage":
        cert.write_bytes(b"-----BEGIN CERTIFICATE-----\nnot base64 at all\n")
        key.write_bytes(os.urandom(300))
    token = _token(tmp_path, f"{GOOD_TOKEN}\n".encode())
    path = tmp_path / "config.toml"
    path.write_text(
        f'[uplink]\ntoken_file = "{token}"\ntls_cert_file = "{cert}"\ntls_key_file = "{key}"\n',
        encoding="utf-8",
    )
    assert onboard_main(["check-config", str(path)]) == 1
    assert_refused(capsys.readouterr().err, path, "uplink.tls_cert_file: certificate or key")


@pytest.mark.skipif(shutil.which("openssl") is None, reason="no openssl to make a certificate")
@pytest.mark.parametrize("encrypted", [False, True])
def test_a_tls_pair_passes_unless_its_key_is_encrypted(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], encrypted: bool
) -> None:
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    cmd = ["openssl", "req", "-x509", "-newkey", "rsa:2048", "-days", "1", "-subj", "/CN=snake",
           "-keyout", str(key), "-out", str(cert)]  # fmt: skip
    cmd += ["-passout", "pass:secret"] if encrypted else ["-nodes"]
    subprocess.run(cmd, capture_output=True, check=True, timeout=60)
    token = _token(tmp_path, f"{GOOD_TOKEN}\n".encode())
    path = tmp_path / "config.toml"
    path.write_text(
        f'[uplink]\ntoken_file = "{token}"\ntls_cert_file = "{cert}"\ntls_key_file = "{key}"\n',
        encoding="utf-8",
    )
    if not encrypted:
        assert onboard_main(["check-config", str(path)]) == 0, capsys.readouterr().err
        return
    assert onboard_main(["check-config", str(path)]) == 1
    assert_refused(capsys.readouterr().err, path, "encrypted")


@pytest.mark.parametrize("kind", ["fifo", "directory", "device"])
def test_a_config_or_scene_path_that_is_no_file_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], kind: str
) -> None:
    path = tmp_path / "x.toml"
    if kind == "fifo":
        os.mkfifo(path)  # opening it would wait for a writer: never opened
    elif kind == "directory":
        path.mkdir()
    else:
        path = Path("/dev/zero")
    assert onboard_main(["check-config", str(path)]) == 1
    assert_refused(
        capsys.readouterr().err, path, "not a regular file" if kind != "directory" else ""
    )
    assert sim_main(["run", str(path)]) == 2
    assert_refused(capsys.readouterr().err, path, "")
