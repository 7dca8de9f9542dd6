"""Paper reproductions. Each package ``trocar.studies.<name>`` keeps its trials (``trial``), summary
(``summary``) and report (``report``, built from the stored records alone) apart and defines ``STUDY``,
a :class:`trocar.runner.Study`, in its ``__init__``; the CLI name is the package name with ``_`` -> ``-``
(registered in the ``trocar.studies`` entry-point group). Helpers shared by the studies: ``_common``."""
