"""Built-in data: highway scenes simulated with Eclipse SUMO and written as NGSIM trajectory text.

``scenes`` (parameters) → ``network`` (plain XML + netconvert) and ``demand`` (fleet, Poisson routes)
→ ``run`` (sumo) → ``fcd`` (FCD → the 18 NGSIM columns) → ``simulate`` (file + JSON sidecar);
``realism`` summarises any recording. SUMO is optional: ``pip install 'trajpool[sim]'``.
"""
