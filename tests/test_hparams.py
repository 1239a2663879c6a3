import pytest

from har_utils.models.hparams import load_hparams, parse_overrides


def test_thesis_values_tables_win_over_prose():
    assert load_hparams("ech", "fnn")["batch_size"] == 32
    assert load_hparams("ccd", "fnn")["epochs"] == 150
    assert load_hparams("ccd", "lstm1s")["window"] == 12
    ts = load_hparams("ech", "tslstm")
    assert ts["windows"] == [3, 7, 12, 15] and ts["batch_size"] == 512 and ts["dropout"] == 0.15
    assert load_hparams("ccd", "tslstm")["windows"] == [7, 12, 20, 25]
    assert load_hparams("ech", "lstm1s")["decay_steps"] == 100000


def test_profile_and_overrides_layering():
    hp = load_hparams("ech", "lstm1s", profile="quick", overrides={"epochs": 3})
    assert hp["epochs"] == 3 and hp["patience"] == 8 and hp["window"] == 3
    assert load_hparams("unknown_task", "fnn")["epochs"] == 100  # default.yaml
    with pytest.raises(ValueError, match="unknown profile"):
        load_hparams("ech", "fnn", profile="nope")
    with pytest.raises(ValueError, match="no hyper-parameters for model"):
        load_hparams("ech", "svm")


def test_parse_overrides_yaml_values():
    assert parse_overrides(["epochs=3", "windows=[3, 7]", "lr=1e-4", "patience=null"]) == {
        "epochs": 3,
        "windows": [3, 7],
        "lr": 1e-4,
        "patience": None,
    }
    with pytest.raises(ValueError, match="key=value"):
        parse_overrides(["epochs"])


@pytest.mark.parametrize("task", ["reach_to_grasp_sized"])
def test_the_real_data_tasks_add_only_the_chosen_skeleton_input_to_the_defaults(task):
    """params/hparams/reach_to_grasp_sized.yaml replaces default.yaml for that task: every model keeps the
    defaults, MS-TCN and MS-GCN add the causal, preprocessed input chosen on validation participants and
    the FNN the trailing window of it (the FNN sees one frame: causal as it is)."""
    from har_utils.models import registry
    from har_utils.models.preprocess import is_causal

    for model in registry.names():
        own, base = load_hparams(task, model), load_hparams("default", model)
        added = {k: v for k, v in own.items() if base.get(k) != v}
        if model in ("mstcn", "msgcn"):
            assert added.pop("causal") is True, model
        if model in ("mstcn", "msgcn", "fnn"):
            steps = added.pop("preprocess")
            names = {s.split(":")[0] for s in steps}
            assert "hand_geometry" in names and is_causal(steps), model
            assert ("trailing" in steps) == (model == "fnn") == ("hand_shape" not in names), model
            assert "operator_scale" in names, model  # each reads the operator's calibration (round 5)
        assert added == {"n_val": 12}, (model, added)
