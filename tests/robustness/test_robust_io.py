"""The single writer (zihdesign._core.io) and the loaders that check output sets (issue 9).

In-process and fast: staged publishing and its rollback, sha256 checks by every
loader, the OUT lock, file modes under the umask, stale staging folders, the failed
``--report`` case, Markdown escaping and the diverged-run summary.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
from pathlib import Path

import pytest
from _cli import EXAMPLES, ROOT, run_inprocess

import zihdesign as z
from zihdesign._core import io as _io
from zihdesign.errors import OutputError

PKG = ROOT / "zihdesign"


def make_set(out: Path, payload: bytes = b"new data", index: dict | None = None):
    with _io.stage(out, "index.json") as st:
        st.write("data.bin", payload)
        st.write("note.txt", "hello")
        return st.publish(index or {"run": payload.decode()})


def entries(out: Path) -> set[str]:
    return {p.name for p in out.iterdir()} - {_io.LOCK_NAME}


# ---------------------------------------------------------------- the one writer
def test_one_atomic_writer_and_no_cli_import_in_the_library():
    """Only zihdesign/_core/io.py creates temp files or renames outputs; the library never
    imports the CLI; _io imports nothing of zihdesign but errors."""
    writers, cli_users = [], []
    for p in PKG.rglob("*.py"):
        text = p.read_text(encoding="utf-8")
        rel = p.relative_to(PKG).as_posix()
        if rel == "_core/io.py" or rel == "sim/_nl_compile.py":  # (compiler cache, below)
            continue
        if re.search(r"mkstemp|NamedTemporaryFile|os\.replace|\.rename\(|write_text\(", text):
            writers.append(rel)
        if not rel.startswith("cli/") and re.search(r"from \.+cli\b|zihdesign\.cli\b", text) \
                and rel != "__main__.py":
            cli_users.append(rel)
    assert writers == [] and cli_users == []
    io_imports = re.findall(r"^from zihdesign\.([\w.]*) import", (PKG / "_core" / "io.py").read_text(), re.M)
    assert io_imports == ["errors"]
    # the nonlinear simulator's compiled-code cache renames a compiler's output, not a
    # user output set: allowed, but nothing else there
    nl = (PKG / "sim" / "_nl_compile.py").read_text(encoding="utf-8")
    assert nl.count("os.replace(") == 1 and "mkstemp" not in nl


def test_publish_writes_index_last_with_digests(tmp_path):
    out = tmp_path / "out"
    paths = make_set(out)
    assert set(paths) == {"data.bin", "note.txt", "index.json"}
    index = json.loads((out / "index.json").read_text())
    assert index["run"] == "new data"
    assert index["outputs"]["data.bin"] == _io.file_digest(out / "data.bin")
    assert index["outputs"]["data.bin"]["bytes"] == len(b"new data")
    _io.check_outputs(out, index, "index.json")
    assert entries(out) == {"data.bin", "note.txt", "index.json"}  # no staging left


def test_check_outputs_names_the_file_that_does_not_belong(tmp_path):
    out = tmp_path / "out"
    make_set(out)
    index = json.loads((out / "index.json").read_text())
    assert _io.read_verified(out, index, "index.json", "data.bin") == b"new data"
    (out / "data.bin").write_bytes(b"new dat!")  # same size, other content
    with pytest.raises(OutputError, match=r"data\.bin does not belong to index\.json"):
        _io.check_outputs(out, index, "index.json")
    with pytest.raises(OutputError, match=r"data\.bin does not belong to index\.json"):
        _io.read_verified(out, index, "index.json", "data.bin")
    (out / "data.bin").unlink()
    with pytest.raises(OutputError, match=r"data\.bin is missing"):
        _io.check_outputs(out, index, "index.json")


def test_publish_rolls_back_when_a_rename_fails(tmp_path, monkeypatch):
    out = tmp_path / "out"
    make_set(out, b"old data")
    before = {n: (out / n).read_bytes() for n in entries(out)}
    real = os.replace
    calls = []

    def failing(src, dst):  # the commit rename of the new index fails, once
        if Path(dst).name == "index.json" and ".staging-" in str(src) and not calls:
            calls.append(dst)
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(_io.os, "replace", failing)
    with pytest.raises(OutputError, match="No space left"):
        make_set(out, b"new data")
    monkeypatch.undo()
    assert calls  # the failure was injected at the last rename, after the companions
    assert {n: (out / n).read_bytes() for n in entries(out)} == before


def test_interrupt_before_publish_keeps_old_set_and_removes_staging(tmp_path):
    out = tmp_path / "out"
    make_set(out, b"old data")
    before = {n: (out / n).read_bytes() for n in entries(out)}
    with pytest.raises(KeyboardInterrupt), _io.stage(out, "index.json") as st:
        st.write("data.bin", b"half")
        raise KeyboardInterrupt
    assert {n: (out / n).read_bytes() for n in entries(out)} == before


def test_new_set_removes_companions_the_old_index_listed(tmp_path):
    out = tmp_path / "out"
    make_set(out)
    with _io.stage(out, "index.json") as st:
        st.write("data.bin", b"only this")
        st.publish({"run": 2})
    assert entries(out) == {"data.bin", "index.json"}  # note.txt was the old set's


def test_stale_staging_of_a_dead_process_is_removed(tmp_path):
    out = tmp_path / "out"
    make_set(out)
    dead = out / f"{_io.STAGING_PREFIX}999999999-abcd"
    (dead / "x").parent.mkdir()
    (dead / "x").write_text("left by SIGKILL")
    tmp = out / ".data.bin.999999999-abcd.tmp"
    tmp.write_text("left by SIGKILL")
    make_set(out)
    assert not dead.exists() and not tmp.exists()


@pytest.mark.parametrize("umask", [0o022, 0o027, 0o002])
def test_modes_follow_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        out = tmp_path / "out"
        make_set(out)
        _io.write_atomic(out / "single.json", "{}")
    finally:
        os.umask(old)
    for name in ("data.bin", "index.json", "single.json"):
        assert (out / name).stat().st_mode & 0o777 == 0o666 & ~umask, name


def test_write_atomic_refuses_a_folder_and_leaves_no_temp(tmp_path):
    (tmp_path / "design.json").mkdir()
    with pytest.raises(OutputError, match="is a folder"):
        _io.write_atomic(tmp_path / "design.json", "{}")
    with pytest.raises(OutputError, match="cannot write"):
        _io.write_atomic(tmp_path / "nowhere" / "x.json", "{}")
    assert [p.name for p in tmp_path.iterdir()] == ["design.json"]


# ---------------------------------------------------------------- the lock
def test_lock_names_the_holder_and_is_reentrant(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    fd = os.open(out / _io.LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o666)
    try:  # a foreign holder: another pid in the lock file, and the flock taken
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.write(fd, b"4242 zihdesign simulate other.toml -o out\n")
        with pytest.raises(OutputError, match=r"in use by another zihdesign run \(4242 "
                           r"zihdesign simulate other\.toml"), _io.lock(out):
            pass
    finally:
        os.close(fd)
    with _io.lock(out, command="outer"), _io.lock(out, command="inner"):
        assert (out / _io.LOCK_NAME).read_text().startswith(f"{os.getpid()} outer")
    with _io.lock(out):  # released: can be taken again
        pass


# ---------------------------------------------------------------- loaders
@pytest.fixture(scope="module")
def sim_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "out"
    v = z.simulate(EXAMPLES / "paper_vb_k1600.toml")
    v.save(out)
    return out


def test_verification_load_checks_the_set(sim_set, tmp_path):
    saved = z.Verification.load(sim_set)
    assert saved.summary["dos"]["steps"] == 200
    assert saved.arrays["success"].shape[-1] == 201
    import shutil

    mixed = tmp_path / "mixed"
    shutil.copytree(sim_set, mixed)
    (mixed / "consensus.png").write_bytes(b"\x89PNG from another run")
    with pytest.raises(OutputError, match=r"consensus\.png does not belong to simulation\.json"):
        z.Verification.load(mixed)


def test_design_report_set_and_from_json(tmp_path, monkeypatch):
    from zihdesign.report import Report, write_report

    d = z.check(EXAMPLES / "paper_vb_k1600.toml")
    pareto = z.pareto(EXAMPLES / "paper_vb_k1600.toml", K_max=2)
    out = tmp_path / "out"
    write_report(d, out, formats=("md",), pareto=pareto)
    index = json.loads((out / "design.json").read_text())
    assert "report.md" in index["outputs"] and len(index["outputs"]) >= 2  # + figures
    assert z.Design.from_json(out / "design.json").parameters == d.parameters
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "&lt;" not in md and "&gt;" not in md and "&amp;" not in md  # not HTML
    assert "\\<" in md or "\\>" in md  # the conditions' relations, escaped for Markdown
    before = {n: (out / n).read_bytes() for n in entries(out)}

    # a failing report (here: the PDF) leaves design.json and the old report set alone
    def broken(self):
        raise RuntimeError("PDF backend exploded")

    monkeypatch.setattr(Report, "pdf_bytes", broken)
    with pytest.raises(RuntimeError, match="exploded"):
        write_report(d, out, formats=("md", "pdf"), pareto=pareto)
    assert {n: (out / n).read_bytes() for n in entries(out)} == before

    # a report file from elsewhere is caught when the design is loaded
    (out / "report.md").write_text("# not this design\n", encoding="utf-8")
    with pytest.raises(OutputError, match=r"report\.md does not belong to design\.json"):
        z.Design.from_json(out / "design.json")


def test_cli_report_refuses_a_mixed_folder(tmp_path, capfd):
    out = tmp_path / "out"
    res = run_inprocess(["design", EXAMPLES / "auv_k1.toml", "-o", out], capfd)
    assert res.code == 0, res.stderr
    assert json.loads((out / "design.json").read_text())["outputs"] == {}
    assert (out / "design.json").stat().st_mode & 0o777 == 0o666 & ~_umask()
    index = json.loads((out / "design.json").read_text())
    index["outputs"] = {"report.html": {"sha256": "0" * 64, "bytes": 3}}
    (out / "design.json").write_text(json.dumps(index))
    (out / "report.html").write_text("old")
    res = run_inprocess(["report", out / "design.json", "--format", "md"], capfd)
    assert res.code == 2 and "report.html does not belong to design.json" in res.stderr


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


# ---------------------------------------------------------------- smaller items (part 5)
def test_markdown_cells_use_backslash_escapes_not_html_entities():
    from zihdesign.report._report import _md_cell

    assert _md_cell("beta0 < C_h | x > 1 & *y*") == r"beta0 \< C\_h \| x \> 1 \& \*y\*"
    assert "&lt;" not in _md_cell("<script>") and "<script>" not in _md_cell("<script>")


def test_diverged_summary_says_where():
    """The lines ``zihdesign simulate`` prints (``str(v.summary())``) say where a run
    diverged."""
    from zihdesign.sim._interface import summary_lines

    summary = {"attempts": 3, "successful_transmissions": 3, "dos_fraction": 0.0,
               "max_consecutive_losses": 0, "final_consensus_error": float("inf"),
               "consensus_reached": False, "consensus_tolerance": 1e-6,
               "quantizer_saturations": 2, "diverged_at_attempt": 3,
               "predicted_consensus_state": None}
    first = summary_lines(summary, T=0.05, steps=400)[0]
    assert first.startswith("DIVERGED at attempt 3 (t = 0.15 s) of 400")
    # the nonlinear summary carries the time only: the attempt is derived from it
    del summary["diverged_at_attempt"]
    summary.update(status="diverged", diverged_at=0.0, attempts=0)
    assert "DIVERGED at attempt 0 (t = 0 s) of 400" in summary_lines(summary, T=0.05, steps=400)[0]
