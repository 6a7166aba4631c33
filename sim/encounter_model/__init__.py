"""Encounters the way the field builds them: the MIT Lincoln Laboratory uncorrelated encounter model.

``model``    the published parameter files (``data/``, BSD-2, MIT LL) parsed into Bayesian networks;
``sampler``  aircraft tracks drawn from them, many at once, inside the model's dynamic limits;
``pairing``  a small UAS on its mission paired with a model intruder at a drawn miss distance,
             with importance weights.
"""
