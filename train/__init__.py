"""Training and evaluation of GCNGrasp-v1/v2 on TaskGrasp-format data (SPEC §4-6).

Entry points: `train.loop.train`, `train.evaluate.evaluate_checkpoint`, `train.checkpoint.load_model`;
the CLI in `train.commands`.
"""
