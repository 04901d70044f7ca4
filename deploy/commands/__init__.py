"""Subcommands of `mrmap`: each module has add_arguments(parser) and run(args) -> int, and is
a thin shell over library functions (parse, call, print/write)."""
