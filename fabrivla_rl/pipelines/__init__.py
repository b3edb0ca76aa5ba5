"""Pipelines: one library function per CLI command that does more than one stage's work.

The CLI parses arguments into a request and calls one of these; tests call them
directly. Each writes its outputs and returns a JSON-ready report.

* :func:`~fabrivla_rl.pipelines.training.train_policy`: samples -> training -> held-out
  check -> optional closed-loop check -> ``train.json``;
* :func:`~fabrivla_rl.pipelines.calibration.calibrate_policy`: expert-state decisions
  (cached per policy fingerprint) -> scale heads -> conformal calibration -> Table 2;
* :func:`~fabrivla_rl.pipelines.evaluation.evaluate_policy`: plan -> closed-loop run ->
  evaluation report;
* :func:`~fabrivla_rl.pipelines.collection.run_collection`: plan -> closed-loop run.
"""
