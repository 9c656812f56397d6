"""An interrupt that arrives while an output is put into place (``io.signals_deferred``) is
delivered after the rename, with a note that the output is complete; the CLI says so."""

from __future__ import annotations

import os
import signal

import pytest

from deltacomp.cli import main
from deltacomp.io import _atomic
from deltacomp.io import AtomicOutput, signals_deferred


def test_a_deferred_interrupt_carries_the_note():
    with pytest.raises(KeyboardInterrupt) as info:
        with signals_deferred("out.csv is complete and in place"):
            signal.raise_signal(signal.SIGINT)  # held back until the block ends
            reached = True
    assert reached
    assert info.value.__notes__ == ["out.csv is complete and in place"]


def test_no_note_when_the_block_failed():
    with pytest.raises(KeyboardInterrupt) as info:
        with signals_deferred("out.csv is complete and in place"):
            signal.raise_signal(signal.SIGINT)
            raise OSError("the rename failed")
    assert not getattr(info.value, "__notes__", None)


@pytest.fixture
def signal_during_rename(monkeypatch):
    """os.replace of deltacomp's outputs receives Ctrl-C (or SIGTERM) while it renames."""
    real = os.replace

    def replace(src, dst, sig=[signal.SIGINT]):
        signal.raise_signal(sig[0])
        return real(src, dst)

    monkeypatch.setattr(_atomic.os, "replace", replace)
    return replace.__defaults__[0]


def test_an_output_interrupted_in_its_rename_is_in_place(tmp_path, signal_during_rename):
    out = tmp_path / "o.txt"
    out.write_text("old")
    with pytest.raises(KeyboardInterrupt) as info:
        with AtomicOutput(out) as a:
            a.file.write(b"new")
    assert out.read_text() == "new"
    assert info.value.__notes__ == [f"{out} is complete and in place"]
    assert [p.name for p in tmp_path.iterdir()] == ["o.txt"]  # no temporary left


@pytest.mark.parametrize("sig, rc, word", [(signal.SIGINT, 130, "interrupted"),
                                           (signal.SIGTERM, 143, "terminated")])
def test_the_cli_says_the_output_was_written(tmp_path, capsys, signal_during_rename, sig, rc, word):
    signal_during_rename[0] = sig
    p = tmp_path / "p.csv"
    p.write_text("x_mm,y_mm,z_mm\n0,-500,0\n10,-520,5\n")
    out = tmp_path / "a.csv"
    assert main(["ik", "--in", str(p), "--out", str(out)]) == rc
    err = capsys.readouterr().err.strip()
    assert err == f"deltacomp ik: {word} (after the output was written: {out} is complete and in place)"
    assert out.read_text().startswith("x_mm,y_mm,z_mm,theta1_deg")
