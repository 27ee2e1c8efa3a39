"""The stage graphs of mzdpd (installed as ``mzdpd.workflows``; docs/design.md §8).

One module per workflow, each defining ``WORKFLOW``, a :class:`mzdpd.pipeline.graph.Workflow`
holding its stages and, as literals the config reads without importing the module
(:mod:`mzdpd.config.workflow_tables`), its ``name`` (the file name) and the scene ``tables``
it needs; a new file here is a new ``scene.workflow`` value:

* ``mzdpd``: md → (map on the fly) → rdf → bi / fm / ibi → friction → model → dpd → validate
  → report;
* ``static``: md → rdf → bi / fm / ibi → potential (no friction, no dynamics);
* ``from_trajectory``: map an existing trajectory → the ``mzdpd`` estimators, dpd, validate,
  report; OpenMM is not imported (unless a System XML is given for the pair forces);
* ``md``: the MD stage alone; ``dpd``: the engine on a model the scene gives.

A stage's ``config`` lists the dotted config paths it reads: they, its inputs' cache keys, the
source of the mzdpd code its entry function can use (:mod:`mzdpd.pipeline.code_version`) and
its ``libraries``' versions make its cache key.
"""
