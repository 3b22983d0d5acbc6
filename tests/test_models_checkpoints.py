"""The one checkpoint reader and strict loader of every model (helpers.models.checkpoints), and the
fixtures' weight rule with shared aliases."""

import argparse

import pytest
import torch
from safetensors.torch import save_file
from torch import nn

from helpers.models._fixture_weights import rule_state_dict
from helpers.models.checkpoints import CheckpointError, read_checkpoint, load_state_dict_checked


def _sd():
    return {"a.weight": torch.arange(6.0).reshape(2, 3), "a.bias": torch.ones(2)}


def test_pt_wrappers_and_module_prefix_are_unwrapped(tmp_path):
    sd = _sd()
    torch.save({"model": {"module." + k: v for k, v in sd.items()}, "args": argparse.Namespace(model="M(x=1)")},
               tmp_path / "w.pth")
    ck = read_checkpoint(tmp_path / "w.pth", "Toy", allowed_globals=[argparse.Namespace])
    assert list(ck.state_dict) == ["a.weight", "a.bias"] and torch.equal(ck.state_dict["a.weight"], sd["a.weight"])
    assert ck.extras["args"].model == "M(x=1)" and ck.metadata == {}
    torch.save({"state_dict": sd}, tmp_path / "s.pt")
    assert set(read_checkpoint(tmp_path / "s.pt", "Toy").state_dict) == set(sd)


def test_safetensors_metadata(tmp_path):
    save_file(_sd(), str(tmp_path / "w.safetensors"), metadata={"format": "toy-v1"})
    ck = read_checkpoint(tmp_path / "w.safetensors", "Toy")
    assert ck.metadata == {"format": "toy-v1"} and ck.extras == {}
    assert torch.equal(ck.state_dict["a.bias"], torch.ones(2))


def test_errors_name_the_file_and_the_hint(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist. get it from X"):
        read_checkpoint(tmp_path / "none.pt", "Toy", "get it from X")
    torch.save(_sd(), tmp_path / "w.pt")
    (tmp_path / "cut.pt").write_bytes((tmp_path / "w.pt").read_bytes()[:100])
    (tmp_path / "cut.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{\"a\":")
    for name in ("cut.pt", "cut.safetensors"):
        with pytest.raises(CheckpointError, match=f"{name}.*truncated.*get it from X"):
            read_checkpoint(tmp_path / name, "Toy", "get it from X")
    torch.save([1, 2], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match="does not hold a state dict of tensors"):
        read_checkpoint(tmp_path / "list.pt", "Toy")
    assert issubclass(CheckpointError, ValueError)


def test_load_state_dict_checked():
    model = nn.Sequential()
    model.a = nn.Linear(3, 2)
    extra = dict(_sd(), **{"head.w": torch.zeros(1)})
    assert load_state_dict_checked(model, extra, "f.pt", "Toy", ignore_prefixes=("head.",)) == ["head.w"]
    assert torch.equal(model.a.weight.detach(), _sd()["a.weight"])
    with pytest.raises(CheckpointError, match="not a Toy checkpoint: 0 of the 2 .* 1 keys are unexpected"):
        load_state_dict_checked(model, extra, "f.pt", "Toy")
    with pytest.raises(CheckpointError, match="wrong shapes.*use preset x"):
        load_state_dict_checked(model, {"a.weight": torch.zeros(3, 3), "a.bias": torch.zeros(2)}, "f.pt", "Toy",
                                config_hint="use preset x")


def test_rule_weights_share_aliases_on_request():
    class Twice(nn.Module):
        def __init__(self):
            super().__init__()
            self.conv = nn.Conv2d(1, 1, 1)
            self.again = nn.ModuleList([self.conv])          # the same conv under a second key

    m = Twice()
    own = rule_state_dict(m)
    shared = rule_state_dict(m, share_aliases=True)
    assert not torch.equal(own["conv.weight"], own["again.0.weight"])
    assert shared["again.0.weight"] is shared["conv.weight"] and torch.equal(shared["conv.weight"], own["conv.weight"])
