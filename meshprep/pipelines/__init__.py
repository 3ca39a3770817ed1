"""The pipeline: the stage registry (:mod:`~meshprep.pipelines.stages`, built from
:mod:`~meshprep.pipelines.registry`), each stage's function composed from its algorithm's
package (``meshprep.split`` … ``meshprep.runtime``) — each ``(inputs, params, progress) ->
(outputs, report)`` —, the artefacts' readers and writers (:mod:`~meshprep.pipelines.artefacts`),
one stage run as its command runs it (:mod:`~meshprep.pipelines.command`) and every stage
cached (:mod:`~meshprep.pipelines.run`). docs/design.md describes them."""
