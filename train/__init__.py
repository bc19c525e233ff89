"""Training and evaluation of GCNGrasp-v1/v2 on TaskGrasp-format data (docs/spec.md#4 to #6).

Entry points: `train.loop.train`, `train.evaluate.run_evaluation`, `train.checkpoint.export_model`
(inference loading is `jaxgrasp.models.load_model`);
the CLI in `train.commands`.
"""
