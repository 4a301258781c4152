"""Small helpers shared by test modules (import as ``from helpers import ...``; pytest puts tests/ on sys.path)."""


class Lazy(dict):
    """A dict that builds missing entries on first use (so ``-k drawer`` builds only the drawer's simulator)."""

    def __init__(self, make):
        super().__init__()
        self.make = make

    def __missing__(self, key):
        self[key] = v = self.make(key)
        return v
