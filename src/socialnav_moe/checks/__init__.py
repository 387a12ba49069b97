"""The checks of the synthetic data set and the diagnoses of a trained model's answers.

Data checks, read by the dataset report (DAG rules ``check_visibility`` and
``check_stated_facts``): can a small probe read from the pixels each fact the planner reads
(:mod:`.visibility`, the facts in :mod:`.visibility_facts`), and does the annotated action follow
from the facts the earlier answers state (:mod:`.stated_facts`, with :mod:`.parse`, :mod:`.decide`
and :mod:`.twins`)? Diagnoses of an evaluation's predictions (subcommands, outside the DAG):
which facts a model's own description gets right (:mod:`.description`) and whether its wrong
actions follow its own description (:mod:`.own_decision`). Import names from their module.
"""
