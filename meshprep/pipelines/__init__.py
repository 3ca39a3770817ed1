"""Stages composed from :mod:`meshprep` and :mod:`shading`: each is
``(inputs, params) -> (outputs, report)``; the command line only parses and writes."""
