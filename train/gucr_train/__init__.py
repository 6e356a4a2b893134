"""gucr_train: trains the network of a gucr map and exports it.

The network predicts, per output pixel, ``L`` panoptic label logits and the
3 local whitened coordinates ``C_p`` of the pixel's building instance
(``S_p = W_l C_p + M_l``), as in Budvytis et al., BMVC 2019. See
``python -m gucr_train --help`` and ``train/README.md``.
"""

__version__ = "0.1.0"
