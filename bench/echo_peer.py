"""The OS floor's far end: echo 8-byte messages from stdin to stdout until EOF.

Imports nothing beyond os and sys, so it starts and exits at once even on a loaded machine.
"""

import os
import sys

MESSAGE_BYTES = 8


def main() -> None:
    stdin, stdout = sys.stdin.fileno(), sys.stdout.fileno()
    while len(message := os.read(stdin, MESSAGE_BYTES)) == MESSAGE_BYTES:
        os.write(stdout, message)


if __name__ == "__main__":
    main()
