import numpy as np
import pytest

from har_utils.core.dataset import frame_table, write_dataset
from har_utils.core.features import pose2d_columns
from har_utils.core.splits import Fold, SplitError, check_disjoint, make_folds


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    cols = pose2d_columns()
    tables = {}
    for op in ("opA", "opB", "opC"):
        for run in range(3):
            rid = f"{op}_r{run}"
            tables[rid] = frame_table(rid, op, np.arange(5), 13, {c: np.zeros(5) for c in cols}, labels=["a"] * 5)
    return write_dataset(
        tmp_path_factory.mktemp("s") / "ds", task="t", classes=["a"], fps=13, groups={"pose2d": cols}, tables=tables
    )


def _parts(f):
    return set(f.train), set(f.val), set(f.test)


def test_thesis_split_one_test_two_val(ds):
    (f,) = make_folds(ds, "thesis", seed=3)
    tr, va, te = _parts(f)
    assert len(te) == 1 and len(va) == 2 and len(tr) == 6
    assert tr | va | te == set(ds.recording_ids)
    assert make_folds(ds, "thesis", seed=3) == [f]  # deterministic under the seed
    assert any(make_folds(ds, "thesis", seed=s)[0].test != f.test for s in range(10))


def test_loro_tests_every_recording_once_without_leakage(ds):
    folds = make_folds(ds, "loro", seed=0)
    assert sorted(t for f in folds for t in f.test) == sorted(ds.recording_ids)
    for f in folds:
        tr, va, te = _parts(f)
        assert not (tr & va or tr & te or va & te)


def test_operator_split_holds_out_whole_operators(ds):
    folds = make_folds(ds, "operator", seed=0)
    assert len(folds) == 3
    for f in folds:
        test_ops = {ds.operator_of(r) for r in f.test}
        assert len(test_ops) == 1
        assert all(ds.operator_of(r) not in test_ops for r in f.train + f.val)


def test_operator_n_validates_on_whole_other_operators(ds):
    folds = make_folds(ds, "operator:1", seed=0)
    assert [f.test for f in folds] == [f.test for f in make_folds(ds, "operator", seed=0)]  # the same test sets
    for f in folds:
        ops = [{ds.operator_of(r) for r in part} for part in (f.train, f.val, f.test)]
        assert [len(o) for o in ops] == [1, 1, 1] and not (ops[0] & ops[1] or ops[1] & ops[2] or ops[0] & ops[2])
        # every recording of the validation operator, none of it in training
        assert sorted(f.val) == sorted(r for r in ds.recording_ids if ds.operator_of(r) in ops[1])
    assert make_folds(ds, "operator:1", seed=0) == folds  # drawn from the seed
    with pytest.raises(SplitError, match="at least 4 operators"):
        make_folds(ds, "operator:2")  # 3 operators: none would be left to train on
    with pytest.raises(SplitError, match="number of validation operators"):
        make_folds(ds, "operator:x")


def test_kfold_groups_by_operator_when_k_matches(ds):
    folds = make_folds(ds, "kfold:3", seed=0)
    assert [len({ds.operator_of(r) for r in f.test}) for f in folds] == [1, 1, 1]


def test_errors(ds):
    with pytest.raises(ValueError, match="unknown split"):
        make_folds(ds, "random")
    with pytest.raises(ValueError, match="no split 'tas:1'"):
        make_folds(ds, "tas:1")
    with pytest.raises(ValueError, match="in both train and test"):
        check_disjoint(Fold("x", ("a", "b"), (), ("b",)))
