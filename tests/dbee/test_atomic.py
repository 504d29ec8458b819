import pytest
import torch

from dbee.atomic import copy_atomic, replaced_atomically, save_torchscript_atomic, torch_save_atomic, write_text_atomic


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    """A writer that raises half way: the target keeps its old contents and the temporary file is gone."""
    target = tmp_path / "summary.json"
    write_text_atomic(target, "old")
    with pytest.raises(RuntimeError, match="killed"):
        with replaced_atomically(target) as tmp:
            assert tmp.parent == target.parent and tmp.name == "summary.tmp.json"  # the suffix kept (savefig reads it)
            tmp.write_text("half")
            raise RuntimeError("killed mid-write")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["summary.json"]


def test_every_writer_replaces_its_target(tmp_path):
    write_text_atomic(tmp_path / "a.txt", "one")
    write_text_atomic(tmp_path / "a.txt", "two")
    copy_atomic(tmp_path / "a.txt", tmp_path / "b.txt")
    torch_save_atomic({"x": torch.arange(3)}, tmp_path / "c.pt")
    save_torchscript_atomic(torch.jit.script(torch.nn.Linear(2, 1)), tmp_path / "d.pt")
    assert (tmp_path / "b.txt").read_text() == "two"
    assert torch.equal(torch.load(tmp_path / "c.pt")["x"], torch.arange(3))
    assert torch.jit.load(str(tmp_path / "d.pt"))(torch.zeros(1, 2)).shape == (1, 1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt", "c.pt", "d.pt"]


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o027, 0o640)])
def test_dataflash_logs_get_the_mode_of_every_other_output(tmp_path, umask, mode):
    """DataFlashWriter's mkstemp made its logs 0600 whatever the umask; they now read like every output."""
    import os

    from dbee.atomic import default_file_mode
    from dbee.sysid.dataflash import DataFlashWriter

    before = os.umask(umask)
    try:
        assert default_file_mode() == mode and os.umask(umask) == umask  # the umask is left as it was
        write_text_atomic(tmp_path / "summary.json", "{}")
        with DataFlashWriter(tmp_path / "flight.bin"):
            pass
    finally:
        os.umask(before)
    assert (tmp_path / "summary.json").stat().st_mode & 0o777 == mode
    assert (tmp_path / "flight.bin").stat().st_mode & 0o777 == mode
