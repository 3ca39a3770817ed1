"""Stage 7, the runtime: the shading equation evaluated on the CPU (:mod:`.evaluate`, the
reference), the time-lapse navigator (:mod:`.navigator`), the GLSL renderer behind ``render``,
``timelapse`` and ``view`` (:mod:`.renderer`), float rasterisation for pictures
(:mod:`.raster`), and the browser viewer's files (``web/``)."""
