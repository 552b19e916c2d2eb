import itertools

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from seqpgm.errors import BackendError, InputError
from seqpgm.mrf import BinaryMRF, LowerLinearEnvelope, available_backends, exhaustive_map
from seqpgm.mrf.inference import build_st_graph

from .strategies import envelopes, mrfs

GRAPH_BACKENDS = ["pymaxflow", "scipy"]


def _envelope_arg(data, mrf, per_clique):
    if mrf.n_cliques == 0:
        return None
    if per_clique:
        return [data.draw(envelopes()) for _ in range(mrf.n_cliques)]
    return data.draw(envelopes())


def _assert_optimal(result, mrf, envelope, best, loss_augment=None):
    objective = result.energy - (result.loss or 0.0)
    tolerance = 1e-9 * max(1.0, abs(best))
    if result.backend == "scipy":
        tolerance += result.energy_error_bound
    assert objective >= best - 1e-9 * max(1.0, abs(best))
    assert objective - best <= tolerance
    assert result.energy == pytest.approx(mrf.energy(result.labels, envelope), rel=1e-12, abs=1e-12)
    assert result.labels.dtype == np.int8 and result.labels.shape == (mrf.n_nodes,)


def test_pymaxflow_is_installed_and_default():
    assert available_backends()[0] == "pymaxflow"


@given(data=st.data(), per_clique=st.booleans())
@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_map_equals_brute_force_for_every_backend(data, per_clique):
    mrf = data.draw(mrfs())
    envelope = _envelope_arg(data, mrf, per_clique)
    _, best = exhaustive_map(mrf, envelope)
    backends = [*GRAPH_BACKENDS, "auto"] + (["separable"] if mrf.is_separable else [])
    for backend in backends:
        result = mrf.map(envelope, backend=backend)
        _assert_optimal(result, mrf, envelope, best)
    if mrf.n_cliques:
        # The thesis' own graph orientation (eq. 4.21 with a_1·W in the unaries) is exact too.
        graph = build_st_graph(mrf, mrf.envelopes(envelope), fold="first")
        from seqpgm.mrf.inference import _solve_pymaxflow

        side, _ = _solve_pymaxflow(graph)
        labels = side[: mrf.n_nodes].astype(np.int8)
        assert mrf.energy(labels, envelope) == pytest.approx(best, rel=1e-9, abs=1e-9)


@given(data=st.data())
@settings(max_examples=150, deadline=None)
def test_loss_augmented_map_equals_brute_force(data):
    mrf = data.draw(mrfs())
    envelope = _envelope_arg(data, mrf, data.draw(st.booleans()))
    truth = np.array(
        data.draw(st.lists(st.integers(0, 1), min_size=mrf.n_nodes, max_size=mrf.n_nodes))
    )
    _, best = exhaustive_map(mrf, envelope, loss_augment=truth)
    for backend in ["auto", *GRAPH_BACKENDS]:
        result = mrf.map(envelope, backend=backend, loss_augment=truth)
        assert result.loss == pytest.approx(np.mean(result.labels != truth))
        _assert_optimal(result, mrf, envelope, best)


def test_loss_augmentation_lowers_both_wrong_labels():
    """Both y* = 0 and y* = 1 nodes get the 1/n bonus (Gould's code forgot the y* = 0 ones)."""
    mrf = BinaryMRF(np.array([[0.0, 0.2], [0.2, 0.0]]))
    truth = np.array([0, 1])
    assert mrf.map().labels.tolist() == [0, 1]
    # n = 2: the wrong label of each node costs 0.2 − 1/2 < 0, so both flip
    result = mrf.map(loss_augment=truth)
    assert result.labels.tolist() == [1, 0]
    assert result.loss == 1.0
    assert result.energy == pytest.approx(0.4)


@given(mrfs(max_nodes=10), envelopes(), st.data())
@settings(max_examples=150, deadline=None)
def test_redundant_lines_change_nothing(mrf, envelope, data):
    if mrf.n_cliques == 0:
        return
    for backend in ["auto", *GRAPH_BACKENDS]:
        full = mrf.map(envelope, backend=backend)
        reduced = mrf.map(envelope.reduced(), backend=backend)
        assert full.energy == pytest.approx(
            reduced.energy,
            rel=1e-9,
            abs=1e-9 + full.energy_error_bound + reduced.energy_error_bound,
        )


@given(mrfs(max_nodes=8), st.data(), st.sampled_from(["last", "first"]))
@settings(max_examples=150, deadline=None)
def test_graph_cut_values_are_energies(mrf, data, fold):
    """For every labelling y: constant + min over the auxiliaries of cut(y, z) = E(y)."""
    if mrf.n_cliques == 0:
        return
    envelope = data.draw(envelopes(max_lines=4))
    graph = build_st_graph(mrf, mrf.envelopes(envelope), fold=fold)
    n_aux = graph.n_nodes - graph.n_variables
    if n_aux > 10:
        return
    from seqpgm.mrf.inference import _cut_value

    aux_sides = np.array(list(itertools.product([False, True], repeat=n_aux)), dtype=bool)
    for y in itertools.islice(itertools.product([0, 1], repeat=mrf.n_nodes), 64):
        y = np.array(y, dtype=np.int8)
        cuts = [_cut_value(graph, np.concatenate([y.astype(bool), side])) for side in aux_sides]
        assert graph.constant + min(cuts) == pytest.approx(mrf.energy(y, envelope), abs=1e-9)


def test_aux_is_latent_completion_of_the_labels():
    mrf = BinaryMRF([[0.0, -1.0]] * 2 + [[0.0, 1.0]] * 2, cliques=[[0, 1], [2, 3]])
    env = LowerLinearEnvelope.tangents(0.5, 4)
    result = mrf.map(env)
    assert result.labels.tolist() == [1, 1, 0, 0]
    np.testing.assert_array_equal(result.aux, env.latent(mrf.clique_values(result.labels)))
    assert result.aux.shape == (2, 3)
    # ragged per-clique envelopes pad with zeros
    ragged = mrf.map([env, LowerLinearEnvelope([1.0], [0.0])])
    assert ragged.aux.shape == (2, 3)
    assert ragged.aux[1].tolist() == [0, 0, 0]


def test_timings_and_backend_are_reported():
    mrf = BinaryMRF(np.zeros((3, 2)), edges=[[0, 1]], cliques=[[0, 1, 2]])
    result = mrf.map(LowerLinearEnvelope([1.0, -1.0], [0.0, 1.0]))
    assert result.backend == "pymaxflow"
    assert result.build_seconds >= 0 and result.solve_seconds >= 0
    assert result.seconds == result.build_seconds + result.solve_seconds
    assert result.loss is None


def test_scipy_error_bound_is_small_on_the_checkerboard():
    from seqpgm.mrf.datasets import checkerboard

    mrf, _ = checkerboard(size=64)
    env = LowerLinearEnvelope.tangents(300.0, 10)
    exact = mrf.map(env, backend="pymaxflow")
    scaled = mrf.map(env, backend="scipy")
    assert 0 <= scaled.energy - exact.energy <= scaled.energy_error_bound + 1e-9
    # int32 holds the flow to about 9 digits: the bound stays tiny next to the energy
    assert scaled.energy_error_bound < 1e-3 * abs(exact.energy)
    coarse = mrf.map(env, backend="scipy", scale=10.0)
    assert 0 <= coarse.energy - exact.energy <= coarse.energy_error_bound + 1e-9


def test_scipy_explicit_scale_that_overflows_int32_is_an_error():
    mrf = BinaryMRF(np.array([[0.0, 1e6], [1e6, 0.0]]), edges=[[0, 1]], edge_weights=[5e5])
    with pytest.raises(BackendError, match="overflows int32"):
        mrf.map(backend="scipy", scale=1e4)
    assert mrf.map(backend="scipy").labels.tolist() == [0, 1]


def test_backend_arguments_are_checked():
    mrf = BinaryMRF(np.zeros((2, 2)), edges=[[0, 1]])
    with pytest.raises(InputError, match="backend must be one of"):
        mrf.map(backend="gpu")
    with pytest.raises(InputError, match="'separable' needs disjoint cliques"):
        mrf.map(backend="separable")
    with pytest.raises(InputError, match="takes no options"):
        mrf.map(backend="pymaxflow", scale=3.0)
    with pytest.raises(InputError, match="only the option 'scale'"):
        mrf.map(backend="scipy", tolerance=3.0)
    with pytest.raises(InputError, match="scale must be a positive"):
        mrf.map(backend="scipy", scale=-1.0)
    with pytest.raises(InputError, match="loss_augment must have shape"):
        mrf.map(loss_augment=[0, 1, 1])
    with pytest.raises(InputError, match="n = 21 > 20"):
        exhaustive_map(BinaryMRF(np.zeros((21, 2))))


def test_modules_import_in_one_direction():
    """envelope → _cliques → inference → model → learning: no module imports a later one."""
    import ast
    from pathlib import Path

    import seqpgm.mrf

    order = ["envelope", "_cliques", "inference", "model", "learning"]
    folder = Path(seqpgm.mrf.__file__).parent
    for position, name in enumerate(order):
        tree = ast.parse((folder / f"{name}.py").read_text(encoding="utf-8"))
        imported = {
            node.module
            for node in ast.walk(tree)
            if isinstance(node, ast.ImportFrom) and node.module  # also TYPE_CHECKING and local
        }
        later = {f"seqpgm.mrf.{module}" for module in order[position + 1 :]}
        assert not imported & later, f"{name} imports {sorted(imported & later)}"
    inference = (folder / "inference.py").read_text(encoding="utf-8")
    assert "mrf._" not in inference.replace("mrf._cliques", "")  # no private MRF attributes
