"""seqpgm: sequence learning with deep networks and probabilistic graphical models.

The three parts of the library:

* :mod:`seqpgm.mrf` -- binary MRFs with weighted lower linear envelope potentials: exact MAP
  inference by st-mincut and learning by latent structural SVM.
* :mod:`seqpgm.rl` -- the Skill-Action hierarchical agent and its baselines.
* :mod:`seqpgm.market` -- stock movement prediction with multi-task DARNNs and sector MRFs.

:func:`torch_threads` runs a block with a given number of torch CPU threads and restores the
count after it (the command line's ``--threads``; one thread per process is the default there).
"""

from seqpgm._util.threads import torch_threads
from seqpgm.errors import SeqpgmError

__version__ = "0.1.0"

__all__ = ["SeqpgmError", "__version__", "torch_threads"]
