"""Not implemented yet."""

import argparse

from bioimp.cli_common import not_implemented


def add_arguments(parser: argparse.ArgumentParser) -> None:
    pass


run = not_implemented
