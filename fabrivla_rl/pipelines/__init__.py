"""Pipelines: the generic orchestration that is not a study (train, collect, evaluate, DAgger).

The CLI parses arguments into a request and calls one of these; tests call them directly.
Each writes its outputs and returns a JSON-ready report. Studies (``fabrivla_rl.studies``)
build on them; nothing here imports a study.

* :func:`~fabrivla_rl.pipelines.training.train_policy`: samples -> training -> held-out
  check -> optional closed-loop check -> ``train.json``;
* :func:`~fabrivla_rl.pipelines.collection.run_collection`: plan -> closed-loop run;
* :func:`~fabrivla_rl.pipelines.evaluation.evaluate_policy`: plan -> closed-loop run ->
  evaluation report (:mod:`~fabrivla_rl.pipelines.evaluation_report`);
* :func:`~fabrivla_rl.pipelines.dagger.run_dagger`: DAgger rounds by simulator cloning.
"""
