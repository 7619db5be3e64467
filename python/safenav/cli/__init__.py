"""The `safenav` command line: one module per command group (`dynamics`, `costmap`,
`meta`, `navigation` for `demo` and `experiment`, `pretrain`, `reproduce`), each
parsing flags and calling the library; `main.build_parser` assembles them, `common`
holds what they share. A command imports the library when it runs, so parsing (and
`--help`) never loads torch or the simulator."""

from safenav.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
