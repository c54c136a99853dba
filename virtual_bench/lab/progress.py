"""What a long command shows while it works: on a terminal a bar with the total and an
ETA (tqdm), otherwise (a log, a CI) plain lines on stderr every tenth of the images.

Order of calls: `progress = ImageProgress(enabled=...)`, given as `progress=` to the job;
`lab.acquire.acquire` calls `progress.start(total, done, label)` once per session and
`progress(shot)` after each image; `progress.close()` at the end. It prints nothing on
stdout (which holds the command's result).
"""
from __future__ import annotations

import sys
import time


class ImageProgress:
    """Images taken against the session's plan; enabled=False shows nothing."""

    def __init__(self, *, enabled: bool = True, stream=None):
        self.enabled = enabled
        self.stream = sys.stderr if stream is None else stream
        self.tty = enabled and self.stream.isatty()
        self.bar = None
        self.total = self.count = self.done0 = 0
        self.label, self.t0 = "", 0.0

    def start(self, total: int, done: int = 0, label: str = "images") -> None:
        """A new session: total shots in its plan, done of them already taken."""
        self.close()
        self.total, self.count, self.done0, self.label = total, done, done, label
        self.t0 = time.monotonic()
        if self.tty:
            from tqdm import tqdm
            self.bar = tqdm(total=total, initial=done, desc=label, unit="img",
                            file=self.stream)
        elif self.enabled:
            self._line(f"{total} images, {done} already taken")

    def __call__(self, shot) -> None:
        self.count += 1
        if self.bar is not None:
            self.bar.update(1)
            return
        step = max(self.total // 10, 1)
        if self.enabled and (self.count % step == 0 or self.count == self.total):
            new = self.count - self.done0
            dt = time.monotonic() - self.t0
            eta = dt / new * (self.total - self.count) if new else 0.0
            self._line(f"image {self.count} of {self.total} ({shot.name}), {dt:.0f} s, "
                       f"about {eta:.0f} s to go")

    def _line(self, text: str) -> None:
        print(f"bcam-lab: {self.label}: {text}", file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
