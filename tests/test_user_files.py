"""No user file is ever deleted (issue 18, section 3).

Each verb that writes a folder records what it wrote in ``.ude-design-files.json``
and may later remove or replace exactly those files. Every case below is a file of
the user's inside a folder the verb wrote before (or a folder of the user's own):
the verb's rerun refuses the folder in one line, and with ``--force`` it writes its
files beside the user's. Either way every user file is there afterwards, byte for
byte. Each case deleted the user's file before the manifest existed.
"""
from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import pytest

from ude_design.cli import main
from ude_design.target import cross

import robustness_plants as rp

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
INTEGRATOR = str(EXAMPLES / "integrator.toml")
MANIFEST = ".ude-design-files.json"

# bytes no verb writes: a NUL, a non-UTF-8 byte, no trailing newline
PNG = b"\x89PNG\r\n\x1a\n-the user's own picture\x00\xff"
TEXT = b"/* the user's own main.c */\nint main(void) { return 0; }\n"


def _tree(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _listed(folder: Path) -> set:
    return set(json.loads((folder / MANIFEST).read_text())["files"])


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: output folder"), err
    return err[0]


def _refused_then_forced(capsys, argv, folder: Path, user: dict, *, force: bool = True,
                         needle: str = "holds files this command did not write") -> None:
    """``argv`` into ``folder`` holding the ``user`` files: refused (nothing changed); with
    ``--force`` written beside them, the user's files kept and not in the manifest."""
    for rel, data in user.items():
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_bytes(data)
    before = _tree(folder)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(argv)
    line = _one_error_line(capsys)
    assert rc == 2 and needle in line, line
    assert any(rel in line for rel in user) or any(Path(rel).parts[0] in line for rel in user)
    assert _tree(folder) == before                   # nothing deleted, nothing added
    if not force:
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        rc = main(argv + ["--force"])
    capsys.readouterr()
    assert rc in (0, 1), rc                         # 1: a verdict, not a refusal
    for rel, data in user.items():
        assert (folder / rel).read_bytes() == data, rel
    assert not set(user) & _listed(folder)
    # the verb's own files are there again, and listed
    assert _listed(folder) == set(_tree(folder)) - set(user) - {MANIFEST}


def _copy(src: Path, tmp_path: Path, name: str) -> Path:
    dst = tmp_path / name
    shutil.copytree(src, dst)
    return dst


# ---------------------------------------------------------------------------- run -o
RUN = ["--no-target", "--duration", "0.05", "--precision", "float"]


@pytest.fixture(scope="module")
def run_plant(tmp_path_factory):
    """examples/integrator.toml with a shorter closed-loop verification (1000 samples,
    [verify].closed_loop_samples): what run writes is the question here, not the check."""
    p = tmp_path_factory.mktemp("plant") / "integrator.toml"
    text = Path(INTEGRATOR).read_text()
    assert "[verify]" not in text
    p.write_text(text + "\n[verify]\nclosed_loop_samples = 1000\n")
    return str(p)


@pytest.fixture(scope="module")
def run_folder(tmp_path_factory, run_plant):
    out = tmp_path_factory.mktemp("run") / "r"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["run", run_plant, "-o", str(out), *RUN]) in (0, 1)
    return out


@pytest.mark.slow
def test_run_keeps_main_c_beside_the_library(run_folder, run_plant, tmp_path, capsys):
    r = _copy(run_folder, tmp_path, "r")
    assert (r / "c" / "float" / "integrator.h").is_file()
    _refused_then_forced(capsys, ["run", run_plant, "-o", str(r), *RUN], r,
                         {"c/float/main.c": TEXT})
    assert (r / "c" / "float" / "integrator.c").is_file() and (r / "report.md").is_file()


@pytest.mark.slow
def test_run_keeps_a_picture(run_folder, run_plant, tmp_path, capsys):
    r = _copy(run_folder, tmp_path, "r")
    _refused_then_forced(capsys, ["run", run_plant, "-o", str(r), *RUN], r,
                         {"whiteboard.png": PNG}, force=False)


# ------------------------------------------------------------------------- target -o
@pytest.fixture(scope="module")
def target_folder(tmp_path_factory):
    if cross.find_toolchain() is None:
        pytest.skip("cross tools missing")
    out = tmp_path_factory.mktemp("target") / "t"
    assert main(["target", INTEGRATOR, "-o", str(out)]) in (0, 1)
    return out


@pytest.mark.slow
@pytest.mark.arm
@pytest.mark.skipif(cross.find_toolchain() is None,
                    reason="cross tools missing; install with: " + cross.install_hint())
def test_target_keeps_main_c_and_size_reports(target_folder, tmp_path, capsys):
    t = _copy(target_folder, tmp_path, "t")
    assert (t / "float" / "manifest.json").is_file() and (t / "size").is_dir()
    _refused_then_forced(capsys, ["target", INTEGRATOR, "-o", str(t)], t,
                         {"float/main.c": TEXT, "size/my_size_report.txt": b"text 1234\n",
                          "size/lib/notes.md": b"# mine\n"})


@pytest.mark.slow
@pytest.mark.arm
@pytest.mark.skipif(cross.find_toolchain() is None,
                    reason="cross tools missing; install with: " + cross.install_hint())
def test_target_all_boards_keeps_main_c_and_size_reports(tmp_path, capsys):
    t = tmp_path / "t"
    assert main(["target", INTEGRATOR, "--board", "all", "-o", str(t)]) in (0, 1)
    capsys.readouterr()
    boards = sorted(p.name for p in t.iterdir() if p.is_dir())
    assert len(boards) == 4
    user = {}
    for b in boards:
        prec = next(p.name for p in (t / b).iterdir() if (p / "manifest.json").is_file())
        user[f"{b}/{prec}/main.c"] = TEXT
        user[f"{b}/size/my_size_report.txt"] = b"text 1234\n"
    _refused_then_forced(capsys, ["target", INTEGRATOR, "--board", "all", "-o", str(t)], t,
                         user, force=False)


# -------------------------------------------------------------- compare -o, report -o
@pytest.fixture(scope="module")
def compare_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare") / "c"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["compare", INTEGRATOR, "-o", str(out), "--structures", "observer_iol_udem",
                     "--duration", "0.05", "--no-target"]) == 0
    return out


@pytest.mark.slow
def test_compare_keeps_a_photo(compare_folder, tmp_path, capsys):
    c = _copy(compare_folder, tmp_path, "c")
    _refused_then_forced(capsys, ["compare", INTEGRATOR, "-o", str(c), "--structures",
                                  "observer_iol_udem", "--duration", "0.05", "--no-target"],
                         c, {"photo.png": PNG})


@pytest.fixture(scope="module")
def report_folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "rep"
    assert main(["report", INTEGRATOR, "-o", str(out), "--duration", "0.05"]) == 0
    return out


@pytest.mark.slow
def test_report_keeps_a_photo(report_folder, tmp_path, capsys):
    rep = _copy(report_folder, tmp_path, "rep")
    _refused_then_forced(capsys, ["report", INTEGRATOR, "-o", str(rep), "--duration", "0.05"],
                         rep, {"photo.png": PNG})


# --------------------------------------------------------------------- robustness -o
SMALL_MC = """
[robustness]
seed = 1
samples = 8
[robustness.parameters]
b = { min = 1.0, max = 3.0 }
"""


@pytest.mark.slow
def test_robustness_keeps_notes_in_its_checkpoint_folder(tmp_path, capsys):
    plant = rp.write(tmp_path, rp.DOUBLE_INTEGRATOR.replace("duration = 2.0", "duration = 0.2")
                     .replace("transient = 1.0", "transient = 0.1"), SMALL_MC)
    rb = tmp_path / "rb"
    argv = ["robustness", str(plant), "-o", str(rb), "--workers", "1"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(argv) == 0
    capsys.readouterr()
    assert (rb / "checkpoint" / "campaign.json").is_file() and (rb / "report.md").is_file()
    results = (rb / "robustness.json").read_bytes()
    _refused_then_forced(capsys, argv, rb, {"checkpoint/notes.txt": b"why seed 1: see log\n"})
    # the forced run is a new campaign of the same settings: the same records
    assert json.loads((rb / "robustness.json").read_bytes())["samples"] == \
        json.loads(results)["samples"]
    # a file of the user's named like one the campaign writes: refused, with --force too
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.md").write_bytes(b"# my report\n")
    for extra in ([], ["--force"]):
        assert main(["robustness", str(plant), "-o", str(mine), "--workers", "1", *extra]) == 2
        assert "report.md" in _one_error_line(capsys)
        assert _tree(mine) == {"report.md": b"# my report\n"}
    # the folder of another verb: its manifest is not replaced either
    other = tmp_path / "other"
    assert main(["design", INTEGRATOR, "--plot", str(other)]) == 0
    capsys.readouterr()
    before = _tree(other)
    assert main(["robustness", str(plant), "-o", str(other), "--workers", "1", "--force"]) == 2
    assert MANIFEST in _one_error_line(capsys)
    assert _tree(other) == before


# --------------------------------------------------------------------- design --plot
@pytest.mark.slow
def test_design_plot_keeps_the_users_pictures(tmp_path, capsys):
    pics = tmp_path / "pics"
    pics.mkdir()
    _refused_then_forced(capsys, ["design", INTEGRATOR, "--plot", str(pics)], pics,
                         {"holiday.png": PNG, "cat.svg": b"<svg xmlns='http://www.w3.org/2000/svg'/>"})
    assert any(p.name.startswith("integrator_") for p in pics.iterdir())


# ------------------------------------------------------------------ generate --force
def test_generate_force_never_replaces_a_folder_named_like_a_library_file(tmp_path, capsys):
    udir = tmp_path / "udir"
    (udir / "wing_rock.c").mkdir(parents=True)
    (udir / "wing_rock.c" / "keep.txt").write_bytes(b"keep me\n")
    before = _tree(udir)
    for extra in ([], ["--force"]):
        assert main(["generate", "wing-rock", "-o", str(udir), *extra]) == 2
        line = _one_error_line(capsys)
        assert "wing_rock.c" in line
        assert _tree(udir) == before and sorted(p.name for p in udir.iterdir()) == ["wing_rock.c"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["udir"]      # no temporary folder


def test_generate_force_never_replaces_a_file_it_did_not_write(tmp_path, capsys):
    udir = tmp_path / "udir"
    udir.mkdir()
    (udir / "wing_rock.h").write_bytes(TEXT)
    (udir / "notes.txt").write_bytes(b"mine\n")
    assert main(["generate", "wing-rock", "-o", str(udir), "--force"]) == 2
    line = _one_error_line(capsys)
    assert "wing_rock.h" in line and "--force" in line
    assert _tree(udir) == {"wing_rock.h": TEXT, "notes.txt": b"mine\n"}
    (udir / "wing_rock.h").unlink()
    assert main(["generate", "wing-rock", "-o", str(udir), "--force"]) == 0
    capsys.readouterr()
    assert (udir / "notes.txt").read_bytes() == b"mine\n"
    assert _listed(udir) == set(_tree(udir)) - {"notes.txt", MANIFEST}
    # the next run replaces its own files only, and still needs --force for the notes
    assert main(["generate", "wing-rock", "-o", str(udir), "--precision", "float"]) == 2
    assert "notes.txt" in _one_error_line(capsys)
    assert main(["generate", "wing-rock", "-o", str(udir), "--precision", "float", "--force"]) == 0
    assert "typedef float wing_rock_real;" in (udir / "wing_rock.h").read_text()
    assert (udir / "notes.txt").read_bytes() == b"mine\n"
