"""Analysis commands outside the DAG's stages: the paper's model sizes and memory per stage
(:mod:`.sizes`, ``python -m socialnav_moe sizes``). Import names from their module.
"""
