"""Save a screenshot of a running Rerun viewer through its gRPC proxy.

Usage: screenshot.py URL OUT.png

The viewer is one started with `rerun --headless --port P --window-size W×H
FILE`; the caller decides when the file has loaded (it polls, comparing
screenshots)."""

import sys

import rerun as rr


def main(url: str, out: str) -> None:
    client = rr.experimental.ViewerClient.connect(url)
    client.save_screenshot(out)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
