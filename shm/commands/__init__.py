"""The ``shm`` command line: one module per group of commands, each a thin parser over the
packages below.

May import: anything in ``shm`` but the top-level API facade.
"""
