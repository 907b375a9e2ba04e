"""The atomic output-folder helper (ude_design.outdir)."""
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from ude_design.errors import OutputError, UdeDesignError
from ude_design.outdir import MANIFEST, check_output_target, output_folder


def listing(root):
    """Every entry under ``root`` but the manifests (checked on their own below)."""
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.name != MANIFEST)


def own(target, files, dirs=()) -> None:
    """Make ``target`` look written by the verb ``test``: the files exist, the manifest
    lists them."""
    for f in files:
        (target / f).parent.mkdir(parents=True, exist_ok=True)
        (target / f).write_text("old")
    (target / MANIFEST).write_text(json.dumps({
        "format": "ude-design output folder", "version": 1, "verb": "test", "name": None,
        "files": list(files), "dirs": list(dirs)}))


def test_new_folder_appears_only_at_the_end(tmp_path):
    target = tmp_path / "a" / "b" / "out"
    with output_folder(target, verb="test") as tmp:
        assert tmp.parent == target.parent and tmp.is_dir() and not any(tmp.iterdir())
        (tmp / "x.txt").write_text("1")
        (tmp / "sub").mkdir()
        (tmp / "sub" / "y.txt").write_text("2")
        assert not target.exists()
    assert (target / "x.txt").read_text() == "1"
    assert (target / "sub" / "y.txt").read_text() == "2"
    # no temporary folder left beside it
    assert listing(tmp_path / "a" / "b") == ["out", "out/sub", "out/sub/y.txt", "out/x.txt"]


@pytest.mark.parametrize("exc", [UdeDesignError("bad input"), RuntimeError("crash"), KeyboardInterrupt()])
def test_failure_leaves_nothing(tmp_path, exc):
    target = tmp_path / "new" / "deeper" / "out"
    with pytest.raises(type(exc)):
        with output_folder(target, verb="test") as tmp:
            (tmp / "half.txt").write_text("half")
            raise exc
    assert listing(tmp_path) == []          # the parents it created are gone too


def test_failure_keeps_an_existing_folder_as_it_was(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    own(target, ["report.md"])
    with pytest.raises(RuntimeError):
        with output_folder(target, verb="test") as tmp:
            (tmp / "report.md").write_text("new")
            raise RuntimeError("crash")
    assert listing(tmp_path) == ["out", "out/report.md"]
    assert (target / "report.md").read_text() == "old"


def test_keep_on_failure(tmp_path):
    target = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with output_folder(target, verb="test", keep_on_failure=True) as tmp:
            (tmp / "evidence.json").write_text("{}")
            raise RuntimeError("verification failed")
    assert listing(tmp_path) == ["out", "out/evidence.json"]
    assert json.loads((target / MANIFEST).read_text())["files"] == ["evidence.json"]


def test_replaces_its_own_folder_and_drops_stale_files(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    own(target, ["report.md", "stale.png", "sub/stale.txt"], dirs=["sub"])
    with output_folder(target, verb="test") as tmp:
        (tmp / "report.md").write_text("new")
    assert listing(tmp_path) == ["out", "out/report.md"]
    assert (target / "report.md").read_text() == "new"
    assert json.loads((target / MANIFEST).read_text())["files"] == ["report.md"]


def test_empty_existing_folder_is_used(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    with output_folder(target, verb="test") as tmp:
        (tmp / "a").write_text("a")
    assert listing(tmp_path) == ["out", "out/a"]


def test_foreign_files_refused_before_the_work(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "thesis.tex").write_text("mine")
    ran = []
    with pytest.raises(OutputError, match=r"holds files this command did not write \(thesis.tex\)"):
        with output_folder(target, verb="test"):
            ran.append(1)
    assert ran == []
    assert listing(tmp_path) == ["out", "out/thesis.tex"]


def test_force_merges_and_keeps_foreign_files(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    own(target, ["a.h", "sub/old.txt"], dirs=["sub"])
    (target / "thesis.tex").write_text("mine")
    (target / "sub" / "mine.txt").write_text("mine")
    with output_folder(target, verb="test", force=True) as tmp:
        (tmp / "a.h").write_text("new")
        (tmp / "sub").mkdir()
        (tmp / "sub" / "new.txt").write_text("new")
    assert listing(tmp_path) == ["out", "out/a.h", "out/sub", "out/sub/mine.txt", "out/sub/new.txt",
                                 "out/thesis.tex"]
    assert (target / "a.h").read_text() == "new"
    assert (target / "thesis.tex").read_text() == (target / "sub" / "mine.txt").read_text() == "mine"
    assert json.loads((target / MANIFEST).read_text())["files"] == ["a.h", "sub/new.txt"]


def test_force_writes_into_a_folder_of_the_users(tmp_path):
    target = tmp_path / "out"
    (target / "sub").mkdir(parents=True)
    (target / "sub" / "mine.txt").write_text("mine")
    with output_folder(target, verb="test", force=True) as tmp:
        (tmp / "sub").mkdir()
        (tmp / "sub" / "b.h").write_text("new")
    assert listing(tmp_path) == ["out", "out/sub", "out/sub/b.h", "out/sub/mine.txt"]
    body = json.loads((target / MANIFEST).read_text())
    assert body["files"] == ["sub/b.h"] and body["dirs"] == []      # sub/ stays the user's
    # the next run replaces b.h, and leaves sub/ (and mine.txt) where they are
    with output_folder(target, verb="test", force=True) as tmp:
        (tmp / "c.h").write_text("new")
    assert listing(tmp_path) == ["out", "out/c.h", "out/sub", "out/sub/mine.txt"]
    # emptied, sub/ is still the user's folder: foreign, never removed
    (target / "sub" / "mine.txt").unlink()
    with pytest.raises(OutputError, match=r"did not write \(sub/\)"):
        check_output_target(target, verb="test")
    with output_folder(target, verb="test", force=True) as tmp:
        (tmp / "c.h").write_text("newer")
    assert listing(tmp_path) == ["out", "out/c.h", "out/sub"]


@pytest.mark.parametrize("mine", ["a.h", "a.h/keep.txt", "sub"])
def test_force_never_replaces_a_foreign_entry_in_the_way(tmp_path, mine):
    # a file of the same name, a folder named like a file, a file where a folder goes
    target = tmp_path / "out"
    (target / mine).parent.mkdir(parents=True, exist_ok=True)
    (target / mine).write_text("mine")
    ran = []
    with pytest.raises(OutputError, match=r"in the way of its files.*not even with --force"):
        with output_folder(target, verb="test", force=True) as tmp:
            ran.append(1)
            (tmp / "a.h").write_text("new")
            (tmp / "sub").mkdir()
            (tmp / "sub" / "b.h").write_text("new")
    assert ran == [1]                      # found when the files are known: at the end
    assert (target / mine).read_text() == "mine"
    assert listing(tmp_path) == ["out", *(f"out/{p}" for p in
                                          sorted({*Path(mine).parents, Path(mine)} - {Path(".")}))]
    # the same, known before the work
    with pytest.raises(OutputError, match="in the way"):
        check_output_target(target, verb="test", force=True, files=["a.h", "sub/b.h"])


def test_a_file_written_meanwhile_is_kept(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    own(target, ["report.md", "old.png"])
    with output_folder(target, verb="test") as tmp:
        (tmp / "report.md").write_text("new")
        (target / "photo.png").write_text("the user's, while the verb runs")
    assert (target / "photo.png").read_text() == "the user's, while the verb runs"
    assert listing(tmp_path) == ["out", "out/photo.png", "out/report.md"]
    # and one in the way of the verb's files is not replaced: nothing is moved
    with pytest.raises(OutputError, match=r"summary.json is not this command's"):
        with output_folder(target, verb="test", force=True) as tmp:
            (tmp / "report.md").write_text("newer")
            (tmp / "summary.json").write_text("{}")
            (target / "summary.json").write_text("the user's")
    assert (target / "summary.json").read_text() == "the user's"
    assert (target / "report.md").read_text() == "new"
    assert listing(tmp_path) == ["out", "out/photo.png", "out/report.md", "out/summary.json"]


def test_a_folder_created_meanwhile_is_merged_into(tmp_path):
    target = tmp_path / "out"
    with output_folder(target, verb="test") as tmp:
        (tmp / "report.md").write_text("new")
        target.mkdir()
        (target / "notes.txt").write_text("mine")
    assert listing(tmp_path) == ["out", "out/notes.txt", "out/report.md"]


@pytest.mark.parametrize("entry", ["../victim.txt", "/etc/hostname", "a/../../victim.txt", ""])
def test_a_manifest_never_names_files_outside_its_folder(tmp_path, entry):
    victim = tmp_path / "victim.txt"
    victim.write_text("keep")
    target = tmp_path / "out"
    target.mkdir()
    (target / "report.md").write_text("old")
    (target / MANIFEST).write_text(json.dumps({
        "format": "ude-design output folder", "verb": "test", "files": ["report.md", entry]}))
    with pytest.raises(OutputError, match="did not write"):      # the manifest is not ours
        check_output_target(target, verb="test")
    # with --force too, that manifest is not replaced: it is not the verb's
    with pytest.raises(OutputError, match=MANIFEST):
        with output_folder(target, verb="test", force=True) as tmp:
            (tmp / "other.md").write_text("new")
    assert victim.read_text() == "keep" and (target / "report.md").read_text() == "old"
    assert listing(tmp_path) == ["out", "out/report.md", "victim.txt"]


def test_a_link_is_never_followed_nor_removed(tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (outside / "a.h").write_text("keep")
    target = tmp_path / "out"
    target.mkdir()
    own(target, ["b.h"])
    (target / "sub").symlink_to(outside)
    with pytest.raises(OutputError, match=r"\(sub\)"):
        check_output_target(target, verb="test")
    # listed as the verb's, a link is still not its file
    (target / "lnk").symlink_to(outside / "a.h")
    (target / MANIFEST).write_text(json.dumps({
        "format": "ude-design output folder", "verb": "test",
        "files": ["b.h", "sub/a.h", "lnk"], "dirs": ["sub"]}))
    with pytest.raises(OutputError, match="lnk, sub"):
        check_output_target(target, verb="test")
    with output_folder(target, verb="test", force=True) as tmp:
        (tmp / "b.h").write_text("new")
    assert (outside / "a.h").read_text() == "keep"
    assert (target / "sub").is_symlink() and (target / "lnk").is_symlink()


def test_another_verbs_folder_is_foreign(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    own(target, ["report.md"])
    with pytest.raises(OutputError, match="written by ude-design test"):
        check_output_target(target, verb="run")
    ran = []
    with pytest.raises(OutputError, match=f"{MANIFEST} is not this command's"):
        with output_folder(target, verb="run", force=True) as tmp:      # refused up front
            ran.append(1)
            (tmp / "report.md").write_text("new")
    assert ran == [] and (target / "report.md").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_the_current_folder_is_refused(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for t in (".", str(tmp_path), "..", "/"):
        with pytest.raises(OutputError, match="is the current folder or holds it"):
            check_output_target(t, verb="test")
    assert listing(tmp_path) == []


def test_target_is_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError, match="exists and is not a folder"):
        with output_folder(f, verb="test"):
            pass
    with pytest.raises(OutputError, match="is not a folder"):
        with output_folder(f / "under" / "it", verb="test"):
            pass
    assert listing(tmp_path) == ["file"]


@pytest.mark.parametrize("where", ["/proc/ude_design_test_out", "/sys/ude_design_test_out",
                                   "/proc/self/ude_design_test_out"])
def test_pseudo_file_systems(where):
    if not os.path.isdir(os.path.dirname(where)):
        pytest.skip("no such file system here")
    with pytest.raises(OutputError, match="output folder"):
        with output_folder(where, verb="test"):
            pass
    assert not os.path.exists(where)


def _refused_as_not_writable(target) -> bool:
    try:
        with output_folder(target, verb="test"):
            pass
    except OutputError as exc:
        return "not writable" in str(exc)
    return False


def test_unwritable_parent(tmp_path):
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        try:
            assert _refused_as_not_writable(ro / "out")
        finally:
            ro.chmod(0o700)
        return
    # root writes everywhere: check as an unprivileged user, in a forked child (the test
    # runner's own folders are closed to that user, so the parent here is one it can see)
    import shutil
    import tempfile
    top = Path(tempfile.mkdtemp(prefix="ude_design_ro_", dir="/tmp"))
    try:
        top.chmod(0o755)
        ro = top / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        pid = os.fork()
        if pid == 0:                                         # pragma: no cover (child)
            code = 3
            try:
                os.setgid(65534)
                os.setuid(65534)
                code = 0 if _refused_as_not_writable(ro / "out") else 1
            finally:
                os._exit(code)
        _, status = os.waitpid(pid, 0)
        assert os.waitstatus_to_exitcode(status) == 0
        assert not (ro / "out").exists()
    finally:
        shutil.rmtree(top)


def test_check_output_target_writes_nothing(tmp_path):
    assert check_output_target(tmp_path / "x" / "y") == tmp_path / "x" / "y"
    assert listing(tmp_path) == []
    with pytest.raises(OutputError):
        check_output_target("")


# ------------------------------------------------------------------- the verbs use it
def test_generate_leaves_nothing_when_the_design_fails(tmp_path, capsys):
    from ude_design.cli import main
    out = tmp_path / "deep" / "lib"
    assert main(["generate", "wing-rock", "-o", str(out), "--observer-poles=40,40"]) == 2
    assert capsys.readouterr().err.startswith("error: [design].observer")
    assert listing(tmp_path) == []


@pytest.mark.slow
def test_generate_replaces_its_library_and_keeps_other_files(tmp_path, capsys):
    from ude_design.cli import main
    out = tmp_path / "lib"
    assert main(["generate", "wing-rock", "-o", str(out)]) == 0
    assert main(["generate", "wing-rock", "-o", str(out), "--precision", "float"]) == 0
    assert "typedef float wing_rock_real;" in (out / "wing_rock.h").read_text()
    (out / "notes.txt").write_text("mine")
    # a file of the user's beside the library: refused, unless --force (which keeps it)
    assert main(["generate", "wing-rock", "-o", str(out)]) == 2
    assert "notes.txt" in capsys.readouterr().err
    assert main(["generate", "wing-rock", "-o", str(out), "--force"]) == 0
    assert (out / "notes.txt").read_text() == "mine"
    assert "typedef double wing_rock_real;" in (out / "wing_rock.h").read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lib"]     # no temporary folder left
    capsys.readouterr()
    # a folder of another library is refused, with --force too (its files are in the way)
    for extra in ([], ["--force"]):
        assert main(["generate", "srv02", "-o", str(out), *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "output folder" in err
        assert "typedef double wing_rock_real;" in (out / "wing_rock.h").read_text()


# ------------------------------------------ a verb's marker beside the user's own files
def _tree(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*") if p.is_file()}


def _user_folder(root: Path, marker: str) -> Path:
    """A folder of the user's: their own file, and the file a verb recognises its folders
    by (a library in a subfolder, a report.md, ...)."""
    (root / "main.c").parent.mkdir(parents=True, exist_ok=True)
    (root / "main.c").write_text("int main(void) { return 0; }\n")
    m = root / marker
    m.parent.mkdir(parents=True, exist_ok=True)
    m.write_text('{"name": "integrator"}\n')
    return root


@pytest.mark.parametrize("verb, marker", [
    ("target", "ctrl/manifest.json"),           # a library generated into a subfolder
    ("target", "b/float/manifest.json"),        # the --board all layout
    ("report", "report.md"),
    ("run", "design.json"),
    ("run", "summary.json"),
    ("compare", "compare.json"),
    ("robustness", "robustness.json"),
])
def test_a_marker_beside_the_users_files_is_not_ours(tmp_path, capsys, verb, marker):
    from ude_design.cli import main
    examples = Path(__file__).resolve().parents[1] / "examples"
    plant = {"robustness": "wing_rock.toml"}.get(verb, "integrator.toml")
    folder = _user_folder(tmp_path / "proj", marker)
    before = _tree(folder)
    rc = main([verb, str(examples / plant), "-o", str(folder)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2, err
    assert len(err) == 1 and "holds files this command did not write" in err[0], err
    assert _tree(folder) == before                     # nothing deleted, nothing added
    # a marker alone (no .ude-design-files.json listing it) is not the verb's either
    (folder / "main.c").unlink()
    before = _tree(folder)
    assert main([verb, str(examples / plant), "-o", str(folder)]) == 2
    assert "holds files this command did not write" in capsys.readouterr().err
    assert _tree(folder) == before
