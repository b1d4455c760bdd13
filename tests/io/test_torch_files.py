"""io.torch_files: .pth files in and out (PyTorch-backed tests skip without it)."""

import sys

import numpy as np
import pytest

from cict_jax.io import torch_files


def test_without_pytorch_reading_and_writing_name_the_install_command(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` raises ImportError
    for call in (lambda: torch_files.read_torch_file(tmp_path / "g.pth"),
                 lambda: torch_files.write_state_dict(tmp_path / "g.pth", {})):
        with pytest.raises(torch_files.TorchNotInstalledError,
                           match=r"needs PyTorch.*pip install -e '\.\[torch\]'"):
            call()
    assert not list(tmp_path.iterdir())


def test_tensors_come_back_as_numpy_in_their_containers(tmp_path):
    torch = pytest.importorskip("torch")
    path = tmp_path / "ckpt.pth"
    torch.save({"state_dict": {"w": torch.arange(6.0).reshape(2, 3),
                               "h": torch.ones(2, dtype=torch.bfloat16),
                               "n": torch.tensor(7)},
                "epoch": 4, "history": [torch.zeros(1)]}, path)
    loaded = torch_files.read_torch_file(path)
    np.testing.assert_array_equal(loaded["state_dict"]["w"], np.arange(6.0).reshape(2, 3))
    assert loaded["state_dict"]["h"].dtype == np.float32  # NumPy has no bfloat16
    assert loaded["state_dict"]["n"].dtype == np.int64 and loaded["epoch"] == 4
    assert isinstance(loaded["history"][0], np.ndarray)


def test_written_state_dicts_load_in_pytorch_and_bad_files_are_named(tmp_path):
    torch = pytest.importorskip("torch")
    path = torch_files.write_state_dict(tmp_path / "sub" / "m.pth",
                                        {"a.weight": np.full((2, 2), 3.0, np.float32)})
    loaded = torch.load(path, weights_only=True)
    assert torch.equal(loaded["a.weight"], torch.full((2, 2), 3.0))
    assert [p.name for p in path.parent.iterdir()] == ["m.pth"]  # no temporary file left
    (tmp_path / "junk.pth").write_bytes(b"not a pickle")
    with pytest.raises(ValueError, match=r"junk\.pth: not a PyTorch file of tensors"):
        torch_files.read_torch_file(tmp_path / "junk.pth")
    # A pickled module (not its state_dict) is refused: loading it would run code.
    torch.save(torch.nn.Linear(2, 2), tmp_path / "module.pth")
    with pytest.raises(ValueError, match="module.pth: not a PyTorch file of tensors"):
        torch_files.read_torch_file(tmp_path / "module.pth")
    with pytest.raises(FileNotFoundError, match="missing.pth: no such file"):
        torch_files.read_torch_file(tmp_path / "missing.pth")
