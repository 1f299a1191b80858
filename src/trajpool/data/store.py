"""Temporary, to be deleted: ``Dataset`` under its old import path for ``tests/test_baselines.py`` (being edited
elsewhere) until its import reads ``from trajpool.data.dataset import Dataset``. Nothing else imports this module;
the dataset now lives in ``data/build.py`` (samples), ``data/dataset.py`` (open, staleness) and ``data/prepare.py``
(writing), the heading in ``data/heading.py``."""

from trajpool.data.dataset import Dataset

__all__ = ["Dataset"]
