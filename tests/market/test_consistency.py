"""Fig. 5.3's consistency measure c_ij = −‖d_ij‖₁ over intervals of P steps."""

import numpy as np
import pandas as pd
import pytest

from seqpgm.errors import DataError, InputError
from seqpgm.market.consistency import consistency_figure, consistency_matrix


def test_consistency_matrix_by_hand():
    # Three symbols, six steps, P = 3: up counts per interval a (2, 1), b (2, 1), c (0, 3).
    labels = np.array(
        [[1, 1, 0], [1, 0, 0], [0, 1, 0], [1, 0, 1], [0, 1, 1], [0, 0, 1]], dtype=np.int8
    )
    # ‖d_ab‖₁ = 0; ‖d_ac‖₁ = |2 − 0| + |1 − 3| = 4; ‖d_bc‖₁ = 4; 6 steps shared by every pair
    expected = 1 - 2 * np.array([[0, 0, 4], [0, 0, 4], [4, 4, 0]]) / 6
    np.testing.assert_allclose(consistency_matrix(labels, interval=3), expected)
    # minmax: c = −‖d‖₁ from −4 … 0 mapped to −1 … 1
    minmax = consistency_matrix(labels, interval=3, scale="minmax")
    np.testing.assert_allclose(
        minmax, 2 * (-np.array([[0, 0, 4], [0, 0, 4], [4, 4, 0]]) + 4) / 4 - 1
    )
    # P = 6, one interval: counts a 3, b 3, c 3: all agree
    np.testing.assert_allclose(consistency_matrix(labels, interval=6), np.ones((3, 3)))


def test_a_short_last_interval_and_absent_steps():
    labels = np.array([[1, 0], [1, 1], [0, 0], [1, 0], [1, 1]], dtype=np.int8)
    mask = np.ones_like(labels, dtype=bool)
    mask[1, 1] = False  # b absent at step 1: the step counts for neither
    # intervals (0–1), (2–3), (4): pair counts over shared steps {0, 2, 3, 4}:
    # a: 1, 1, 1; b: 0, 0, 1 → ‖d‖₁ = 2 over 4 shared steps
    c = consistency_matrix(labels, mask, interval=2)
    assert c[0, 1] == pytest.approx(1 - 2 * 2 / 4) and c[1, 0] == c[0, 1]
    assert c[0, 0] == c[1, 1] == 1.0


def test_bad_inputs_are_input_errors():
    with pytest.raises(InputError, match="interval must be a positive integer"):
        consistency_matrix(np.zeros((3, 2)), interval=0)
    with pytest.raises(InputError, match="labels must be 0 or 1"):
        consistency_matrix(np.full((3, 2), 2))


def test_consistency_figure_of_a_run(market, tmp_path):
    from seqpgm.market.training import TrainConfig, train
    from tests.market import QUIET

    config = TrainConfig(
        data=str(market / "bars.parquet"), model="darnn-mrf", sectors=str(market / "sectors.csv"),
        epochs=1, lag=10, hidden=4, batch_size=1024, mrf_lines=3,
    )  # fmt: skip
    train(config, tmp_path / "mrf", **QUIET)
    line = consistency_figure(tmp_path / "mrf", "S1", tmp_path / "fig.png")
    assert (tmp_path / "fig.png").stat().st_size > 0 and "sector S1 (3 symbols)" in line
    # A constant answer scores +1.000 against itself: the line must say what that is.
    frame = pd.read_parquet(tmp_path / "mrf" / "predictions.parquet")
    frame["pred_mrf"] = 0
    frame.to_parquet(tmp_path / "mrf" / "predictions.parquet", index=False)
    constant = consistency_figure(tmp_path / "mrf", "S1", tmp_path / "fig.png").splitlines()
    assert "model + MRF +1.000" in constant[0]
    assert constant[-1].startswith("warning: the model + MRF answers 'not up' for at least 99%")
    with pytest.raises(InputError, match=r"'S9' is not a sector of .*; its sectors: S0, S1"):
        consistency_figure(tmp_path / "mrf", "S9", tmp_path / "no.png")
    plain = TrainConfig(data=config.data, model="lstm", epochs=1, lag=10, hidden=4)
    train(plain, tmp_path / "lstm", **QUIET)
    with pytest.raises(DataError, match="holds no MRF predictions"):
        consistency_figure(tmp_path / "lstm", "S1", tmp_path / "no.png")
    assert not (tmp_path / "no.png").exists()
