"""Binary MRFs with weighted lower linear envelope potentials (thesis ch. 4).

Public API
----------
LowerLinearEnvelope
    ψ(W) = min_k a_k·W + b_k, its reduction, breakpoints and θ parameterisation (eq. 4.24).
BinaryMRF
    Unary, pairwise and clique potentials; ``energy`` and exact ``map`` by st-mincut;
    ``BinaryMRF.grid`` builds image MRFs (4/8-neighbour edges, block or segment cliques).
MapResult
    What ``BinaryMRF.map`` returns (``.image`` gives the labels as an image).
map_inference, available_backends, exhaustive_map
    The inference entry point, the installed max-flow backends, a brute-force oracle.
LatentSSVM, EnvelopeSSVM
    Learners (scikit-learn contract): the latent structural SVM of §4.3 and the Gould-2015
    structural SVM baseline.
SeparableBatch, separable_map, separable_energy, SeparableMap
    Many separable MRFs (disjoint cliques, no pairwise terms) as flat arrays, and their exact
    MAP in closed form in one vectorised call (the sector MRF of ch. 5 over all time steps).
SeparableLatentSSVM
    The latent structural SVM of §4.3 for such batches, with unaries linear in node features
    and one shared envelope or one per envelope id.

Modules import in one direction: envelope → _cliques → separable → inference → model →
learning → separable_learning.
ConvergenceWarning
    What the learners warn with when they stop at an iteration cap.
save_boards, save_envelopes
    PNG figures of label maps / images and of envelopes (matplotlib, imported when called).
"""

from seqpgm.mrf.envelope import LowerLinearEnvelope
from seqpgm.mrf.inference import MapResult, available_backends, exhaustive_map, map_inference
from seqpgm.mrf.learning import ConvergenceWarning, EnvelopeSSVM, LatentSSVM
from seqpgm.mrf.model import BinaryMRF
from seqpgm.mrf.plots import save_boards, save_envelopes
from seqpgm.mrf.separable import SeparableBatch, SeparableMap, separable_energy, separable_map
from seqpgm.mrf.separable_learning import SeparableLatentSSVM

__all__ = [
    "BinaryMRF",
    "ConvergenceWarning",
    "EnvelopeSSVM",
    "LatentSSVM",
    "LowerLinearEnvelope",
    "MapResult",
    "SeparableBatch",
    "SeparableLatentSSVM",
    "SeparableMap",
    "available_backends",
    "exhaustive_map",
    "map_inference",
    "save_boards",
    "save_envelopes",
    "separable_energy",
    "separable_map",
]
