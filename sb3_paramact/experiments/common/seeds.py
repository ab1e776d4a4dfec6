"""Seeds of evaluation episodes, kept apart from each other and from the training seeds (0, 1, ...).

Checkpoint selection (``compare``) uses ``EVAL_SEED_BASE + i``; ``compare``'s final test uses
``TEST_SEED_BASE + j``, so that a best model is never measured on the episodes that chose it. ``adapt``
measures on ``compare``'s test episodes by default, and on its own, ``ADAPT_TEST_SEED_BASE + j``, with
``--test-episodes``: fresh episodes that neither chose nor tested a grid's model. The same for every run, so
runs are compared on the same episodes.
"""

EVAL_SEED_BASE = 10_000
TEST_SEED_BASE = 1_000_000
ADAPT_TEST_SEED_BASE = 2_000_000
