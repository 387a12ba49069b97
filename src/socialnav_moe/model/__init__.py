"""The VLM: build (tiny configs or published checkpoints; :mod:`.build`), the upcycled MoE
(:mod:`.moe`), the tokenizer (:mod:`.tokenizer`), saving and loading its weights
(:mod:`.weights`) and the decoder of one dialogue turn with key/value cache reuse
(:mod:`.decode`). Import names from their module.
"""
