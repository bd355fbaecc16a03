"""The committed reference models were trained on data the documented collection command still makes."""

import pytest
import torch

from host.cli import main
from host.learn.train import PREFIX_SECONDS, load_dataset

# README: `host collect --out rec6h --hours 6 --seed 6`; its first 10 minutes are what a 10-minute run records
MODELS = ("models/lstm64.pt", "models/lstm64-long.pt")


@pytest.fixture(scope="module")
def first_minutes(tmp_path_factory):
    root = tmp_path_factory.mktemp("repro") / "rec"
    assert main(["collect", "--out", str(root), "--minutes", str(PREFIX_SECONDS / 60), "--seed", "6", "--quiet"]) == 0
    return load_dataset(root)


@pytest.mark.parametrize("path", MODELS)
def test_the_documented_collection_reproduces_the_reference_recording(first_minutes, path):
    trained_on = torch.load(path, weights_only=False)["data"]
    assert trained_on["prefix_sha256"], f"{path} carries no prefix fingerprint"
    assert first_minutes.identity["prefix_sha256"] == trained_on["prefix_sha256"], (
        f"`host collect --hours 6 --seed 6` no longer makes the recording {path} was trained on; "
        "collect it again, retrain the references and update docs/figures/bench-train.json")


def test_the_fingerprint_sees_a_change_in_the_data(first_minutes):
    from host.learn.train import prefix_fingerprint

    commands, tension = first_minutes.commands.copy(), first_minutes.tension.copy()
    rate = first_minutes.identity["rate_hz"]
    assert prefix_fingerprint(commands, tension, rate) == first_minutes.identity["prefix_sha256"]
    tension[1234, 1] += 1e-5  # 10 uN on one tick of one cable
    assert prefix_fingerprint(commands, tension, rate) != first_minutes.identity["prefix_sha256"]
    assert prefix_fingerprint(commands[:100], tension[:100], rate) == ""  # too short to say
