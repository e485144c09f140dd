"""Not implemented yet."""

from bioimp.cli_common import add_service_arguments, not_implemented

add_arguments = add_service_arguments
run = not_implemented
