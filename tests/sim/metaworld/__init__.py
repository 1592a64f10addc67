# A package, like tests/sim: see the note in tests/sim/__init__.py (it must not shadow the `metaworld` package).
