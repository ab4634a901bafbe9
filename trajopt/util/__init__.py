"""Small helpers every layer may use: atomic files and strict JSON (:mod:`.io`), the bounded
build cache (:mod:`.lru`), the registry of the process's caches (:mod:`.caches`) and the
request limits (:mod:`.limits`).

They import only :mod:`trajopt.errors`: nothing of the model or above.
"""
