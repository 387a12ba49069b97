"""Text scoring shared by training and evaluation: the BERTScore scorer (:mod:`.bertscore`)
behind the SSR reward of RFT and the evaluation's BERTScore. Import names from their module.
"""
