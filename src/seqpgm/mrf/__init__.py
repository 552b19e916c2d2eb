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

Modules import in one direction: envelope → _cliques → inference → model → learning.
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

__all__ = [
    "BinaryMRF",
    "ConvergenceWarning",
    "EnvelopeSSVM",
    "LatentSSVM",
    "LowerLinearEnvelope",
    "MapResult",
    "available_backends",
    "exhaustive_map",
    "map_inference",
    "save_boards",
    "save_envelopes",
]
