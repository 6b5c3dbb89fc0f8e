"""The command-line layer: the only part of the package that knows argparse."""
