"""Small helpers every layer may use: atomic files and strict JSON (:mod:`.io`), the bounded
build cache (:mod:`.lru`) and the request limits (:mod:`.limits`).

They import only :mod:`trajopt.errors`: nothing of the model or above.
"""
