"""Outputs for people (ARCHITECTURE §10): overlays, figures, 3D snapshots and HTML pages.

* :mod:`.overlays` — segmentation overlay montages (written by ``heartsteer segment``);
* :mod:`.data` — a patient results folder loaded once (:func:`~.data.load_results`);
* :mod:`.figures` — matplotlib figures as PNG; :mod:`.snapshots` — off-screen pyvista renders;
* :mod:`.viewer` — the data of the page's interactive 3D view (a self-contained canvas viewer);
* :mod:`.patient` — ``report.html`` of one patient; :mod:`.study` — the comparison page of a study;
* :mod:`.html` — the jinja2 templates of ``templates/`` (autoescaped); :mod:`.options` — the ``report:`` config;
* :mod:`.metrics` — ``metrics.json`` (ARCHITECTURE §8).
"""
