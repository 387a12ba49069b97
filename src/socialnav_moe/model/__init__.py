"""The VLM: build (tiny configs or published checkpoints; :mod:`.build`), the upcycled MoE
(:mod:`.moe`), the tokenizer (:mod:`.tokenizer`), save/load (:mod:`.io`), the decoder of one
dialogue turn with key/value cache reuse (:mod:`.decode`) and the BERTScore scorer that the SSR
reward and the evaluation share (:mod:`.bertscore`). Import names from their module.
"""
