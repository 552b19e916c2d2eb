"""Binary MRFs with weighted lower linear envelope potentials (thesis ch. 4).

Public API
----------
LowerLinearEnvelope
    ψ(W) = min_k a_k·W + b_k, its reduction, breakpoints and θ parameterisation (eq. 4.24).
BinaryMRF
    Unary, pairwise and clique potentials; ``energy`` and exact ``map`` by st-mincut.
MapResult
    What ``BinaryMRF.map`` returns.
map_inference, available_backends, exhaustive_map
    The inference entry point, the installed max-flow backends, a brute-force oracle.
LatentSSVM, EnvelopeSSVM
    Learners (scikit-learn contract): the latent structural SVM of §4.3 and the Gould-2015
    structural SVM baseline.
"""

from seqpgm.mrf.envelope import LowerLinearEnvelope
from seqpgm.mrf.inference import MapResult, available_backends, exhaustive_map, map_inference
from seqpgm.mrf.learning import EnvelopeSSVM, LatentSSVM
from seqpgm.mrf.model import BinaryMRF

__all__ = [
    "BinaryMRF",
    "EnvelopeSSVM",
    "LatentSSVM",
    "LowerLinearEnvelope",
    "MapResult",
    "available_backends",
    "exhaustive_map",
    "map_inference",
]
