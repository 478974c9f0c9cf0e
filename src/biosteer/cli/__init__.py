"""The ``biosteer`` command line. Each command lives in its own module and is added here."""

from __future__ import annotations

import click

from biosteer import __version__
from biosteer.cli.mmc import mmc_ideal_cmd
from biosteer.cli.reproduce import reproduce_cmd
from biosteer.cli.ros import deploy_cmd, log2nc_cmd, testbed_cmd
from biosteer.cli.run import plot_cmd, run_cmd, scenarios_cmd
from biosteer.cli.sweep import sweep_cmd


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="biosteer")
def main() -> None:
    """Biomimetic steering laws: simulate, analyse, reproduce the paper, run robots."""


main.add_command(run_cmd)
main.add_command(scenarios_cmd)
main.add_command(plot_cmd)
main.add_command(mmc_ideal_cmd)
main.add_command(reproduce_cmd)
main.add_command(sweep_cmd)
for _ros_cmd in (deploy_cmd, testbed_cmd, log2nc_cmd):
    main.add_command(_ros_cmd)
