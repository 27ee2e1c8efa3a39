"""The stage functions the workflows in ``workflows/`` name. Each takes a
:class:`mzdpd.pipeline.runner.StageContext`, writes its artifacts into ``context.folder`` (each
under a temporary name, renamed when complete) and returns a JSON-able summary."""
