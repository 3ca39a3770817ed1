"""The pipeline: the stage registry (:mod:`~meshprep.pipelines.stages`, built from
:mod:`~meshprep.pipelines.registry`), the stage functions composed from :mod:`meshprep` and
:mod:`meshprep.shading` — each ``(inputs, params, progress) -> (outputs, report)`` —, the
artefacts' readers and writers (:mod:`~meshprep.pipelines.artefacts`), one stage run as its
command runs it (:mod:`~meshprep.pipelines.command`) and every stage cached
(:mod:`~meshprep.pipelines.run`). docs/design.md describes them."""
