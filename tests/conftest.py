"""Shared test settings: one torch thread, so that tests are reproducible and do not oversubscribe."""

import torch as th

th.set_num_threads(1)
