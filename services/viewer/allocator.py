"""Rerun's native allocator (mimalloc, built into ``rerun_bindings``) returns freed memory to the
system at once in the viewer, instead of after its default 1 s purge delay.

Imported for its effect, before ``rerun``: mimalloc reads ``MIMALLOC_PURGE_DELAY`` when the
library loads. Why: with the file streamed without footer (``ViewerConfig.stream_footer``) the
viewer's Python heap and glibc's heap are flat over a long run, but its RSS still grew: pages
mimalloc had freed yet kept, as Rerun's threads keep allocating every few milliseconds. With a
purge delay of 0 it is flat, for no measurable CPU. An environment that sets the variable keeps
its own value. Measurements: docs/experiments-viewer.md.
"""

from __future__ import annotations

import os

PURGE_DELAY_ENV = "MIMALLOC_PURGE_DELAY"
PURGE_DELAY_MS = "0"

os.environ.setdefault(PURGE_DELAY_ENV, PURGE_DELAY_MS)
