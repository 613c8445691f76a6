"""Screenshots of the page `vf-drake simulate` serves, mid-run and on the recording (README's
docs/meshcat_scene.png), with headless chromium (Debian: `apt-get install -y chromium`).

Runs the real command, `vf-drake simulate --realtime-rate 1`, on a pseudo-terminal (as from a
user's shell, so that it keeps serving the recording after the run), captures the live page when
the simulated time reaches --at, captures the page again once the command says "recording ready",
then stops it with Ctrl-C (SIGINT) and puts the two pictures side by side:

    python tools/meshcat_screenshot.py [--out docs/meshcat_scene.png] [--at 20] [--duration 30]
        [--camera work|scene] [--size W H] [--open-controls] [--live-only] [-- more simulate options]

README's docs/meshcat_master.png, the browser master with its controls open, mid-run:

    python tools/meshcat_screenshot.py --out docs/meshcat_master.png --at 5 --duration 8 \
        --open-controls --live-only --size 1400 850 -- --master meshcat
"""

import argparse
import fcntl
import os
import pty
import re
import select
import signal
import struct
import subprocess
import sys
import tempfile
import termios
import time

from vf_drake.visualization import OPEN_CONTROLS, capture_page

_URL = re.compile(r"Meshcat: (http://\S+)")
_PROGRESS = re.compile(r"(\d+(?:\.\d+)?)/\d+(?:\.\d+)? s")


class Command:
    """`vf-drake ARGS` on a pseudo-terminal; `wait_for(pattern)` reads its output."""

    def __init__(self, args):
        master, slave = pty.openpty()
        # a terminal's size (a fresh pty has 0 columns, and the progress bar would be empty)
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))
        self.process = subprocess.Popen([sys.executable, "-m", "vf_drake.cli", *args],
                                        stdin=slave, stdout=slave, stderr=slave,
                                        start_new_session=True)
        os.close(slave)
        self._fd = master
        self.output = ""

    def wait_for(self, pattern: re.Pattern, timeout: float, after: int = 0):
        """The last match of `pattern` in the output from position `after` on, waiting up to
        `timeout` seconds for one."""
        end = time.monotonic() + timeout
        while self._read(0.0):  # what is there already
            pass
        while time.monotonic() < end:
            matches = list(pattern.finditer(self.output, after))
            if matches:
                return matches[-1]
            if self.process.poll() is not None and not self._read(0.0):
                break
            self._read(0.2)
        sys.exit(f"vf-drake did not print {pattern.pattern!r}; its output:\n{self.output[-2000:]}")

    def _read(self, timeout: float) -> bool:
        ready, _, _ = select.select([self._fd], [], [], timeout)
        if not ready:
            return False
        try:
            data = os.read(self._fd, 65536)
        except OSError:
            return False
        self.output += data.decode(errors="replace")
        return bool(data)

    def interrupt(self, timeout: float = 60.0) -> int:
        """Ctrl-C, reading the output meanwhile (a full pty would block the command's last words)."""
        self.process.send_signal(signal.SIGINT)
        end = time.monotonic() + timeout
        while self.process.poll() is None and time.monotonic() < end:
            self._read(0.2)
        return self.process.wait(timeout=max(end - time.monotonic(), 1.0))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/meshcat_scene.png")
    parser.add_argument("--at", type=float, default=20.0, metavar="S",
                        help="simulated time of the mid-run screenshot [s]")
    parser.add_argument("--duration", type=float, default=30.0, metavar="S",
                        help="simulated time of the run [s] (real time: it takes as long)")
    parser.add_argument("--camera", choices=("work", "scene"), default="work")
    parser.add_argument("--size", type=int, nargs=2, default=[960, 640], help="of each view [px]")
    parser.add_argument("--open-controls", action="store_true",
                        help="open Meshcat's control panel (sliders, buttons) before each capture")
    parser.add_argument("--live-only", action="store_true",
                        help="only the mid-run view (no capture of the recording)")
    parser.add_argument("simulate_options", nargs="*", help="more `vf-drake simulate` options")
    args = parser.parse_args(argv)
    if not 0 < args.at < args.duration:
        parser.error("--at must lie inside the run (0 < --at < --duration)")

    run = Command(["simulate", "--realtime-rate", "1", "--duration", str(args.duration),
                   "--camera", args.camera, *args.simulate_options])
    try:
        url = run.wait_for(_URL, timeout=300).group(1)
        start = len(run.output)
        while float(run.wait_for(_PROGRESS, timeout=args.duration + 300, after=start).group(1)) < args.at:
            time.sleep(0.05)
        script = OPEN_CONTROLS if args.open_controls else None
        with tempfile.TemporaryDirectory() as tmp:
            live, recording = f"{tmp}/live.png", f"{tmp}/recording.png"
            _capture(url, live, args.size, script)
            print(f"mid-run: captured {url} at t >= {args.at} s", flush=True)
            if args.live_only:
                _side_by_side([live], args.out)
            else:
                run.wait_for(re.compile("recording ready at"), timeout=args.duration + 300)
                _capture(url, recording, args.size, script)
                print(f"recording: captured {url} after the run", flush=True)
                _side_by_side([live, recording], args.out, crop_top=50)
    finally:
        if run.process.poll() is None:
            code = run.interrupt()
            if code != 0:
                print(f"vf-drake simulate exited with {code} on Ctrl-C", file=sys.stderr)
    print(args.out)


def _capture(url, out, size, script=None, attempts=3):
    """capture_page, tried again if chromium stalls (software rendering on a busy machine)."""
    for attempt in range(attempts):
        try:
            return capture_page(url, out, size, settle=3.0, timeout=180, script=script)
        except RuntimeError as e:
            print(f"chromium: {e} (attempt {attempt + 1} of {attempts})", file=sys.stderr)
    sys.exit(f"could not capture {url}")


def _side_by_side(files, out, crop_top=0):
    """Concatenate the screenshots left to right (cropping Meshcat's control bar)."""
    from PIL import Image

    images = [Image.open(f).convert("RGB") for f in files]
    images = [im.crop((0, crop_top, im.width, im.height)) for im in images]
    canvas = Image.new("RGB", (sum(im.width for im in images) + 8 * (len(images) - 1),
                               max(im.height for im in images)), "white")
    x = 0
    for im in images:
        canvas.paste(im, (x, 0))
        x += im.width + 8
    canvas.save(out, optimize=True)


if __name__ == "__main__":
    main()
