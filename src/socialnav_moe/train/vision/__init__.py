"""Tiny vision towers pretrained here (smoke/tiny profiles), standing in for the paper's
web-pretrained SigLIP and CLIP encoders.

* :mod:`.tower`: the towers (``transformers`` SigLIP / CLIP vision configs), sine-cosine
  position init, image normalisation, features.
* :mod:`.caption_encoder`: the small text encoder the tower is contrasted against.
* :mod:`.losses`: SigLIP's pairwise sigmoid loss and CLIP's symmetric InfoNCE.
* :mod:`.corpus`: the pretraining corpus reader (``images.npy`` + ``captions.jsonl``).
* :mod:`.probe`: the linear probe of a tower's features on the action labels.
* :mod:`.pretrain`: the ``pretrain-vision`` stage (training loop, outputs).
"""
