"""TaskGrasp's label vocabulary, shared by the data format (`jaxgrasp.data`) and the synthetic
world's class/task table (`jaxgrasp.world.catalog`), which both import it.
"""

#: Stage-1 (object, task) labels, `task1_results.txt`.
TASK1_LABELS = ("True", "Weak True", "False", "Weak False")
#: The Stage-1 labels that make a Stage-2 pair (its grasps are labelled); the others become
#: synthetic negatives for training.
TASK1_POSITIVE = ("True", "Weak True")
#: Stage-2 grasp labels, `task2_results.txt`: only 1 is positive; 0 (unclear), -1 and -2 negative.
GRASP_LABELS = (1, 0, -1, -2)
