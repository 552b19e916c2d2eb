"""seqpgm: sequence learning with deep networks and probabilistic graphical models.

The three parts of the library:

* :mod:`seqpgm.mrf` -- binary MRFs with weighted lower linear envelope potentials: exact MAP
  inference by st-mincut and learning by latent structural SVM.
* :mod:`seqpgm.rl` -- the Skill-Action hierarchical agent and its baselines.
* :mod:`seqpgm.market` -- stock movement prediction with multi-task DARNNs and sector MRFs.
"""

from seqpgm.errors import SeqpgmError

__version__ = "0.1.0"

__all__ = ["SeqpgmError", "__version__"]
