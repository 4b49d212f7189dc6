"""The ``mts-eval`` command line: parse, call the library, print. Nothing else lives here."""

from __future__ import annotations

import json
import sys
from typing import Any

import click
import numpy as np

from mts_eval import __version__
from mts_eval.errors import MtsError
from mts_eval.geometry import GEOMETRIES, get_geometry


class _Group(click.Group):
    """A click group that turns MtsError into one ``error:`` line and exit code 2."""

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except MtsError as err:
            click.echo(f"error: {err}", err=True)
            sys.exit(2)


@click.group(cls=_Group)
@click.version_option(__version__, prog_name="mts-eval")
def main() -> None:
    """Replay, tune and report 3D Move to See camera-array trials."""


@main.group(cls=_Group)
def geometry() -> None:
    """Camera-array geometries (offsets of each camera from the reference)."""


@geometry.command("list")
def geometry_list() -> None:
    """List the geometry presets and their parameters."""
    for name, (_, defaults, about) in GEOMETRIES.items():
        params = ",".join(f"{k}={v:g}" for k, v in defaults.items())
        click.echo(f"{name + (':' + params if params else ''):28s} {about}")


@geometry.command("show")
@click.argument("spec")
@click.option("--json", "as_json", is_flag=True, help="Print JSON instead of a table.")
def geometry_show(spec: str, as_json: bool) -> None:
    """Show a geometry: SPEC is a preset (``sphere:r=0.06``) or a .toml file."""
    d = get_geometry(spec).to_dict()
    if as_json:
        click.echo(json.dumps(d, indent=2))
        return
    click.echo(
        f"{d['name']} {d['params'] or ''}  reference camera {d['reference_index']}, "
        f"image {d['image_size'][0]}x{d['image_size'][1]}, "
        f"FOV {d['fov_deg'][0]:g} x {d['fov_deg'][1]:g} deg"
    )
    click.echo(
        f"{'cam':>3} {'x':>8} {'y':>8} {'z':>8}   {'u_x':>7} {'u_y':>7} {'u_z':>7}  {'|v|':>7}"
    )
    for c in d["cameras"]:
        v, u = np.array(c["offset"]), np.array(c["unit"])
        click.echo(
            f"{c['index']:>3} {v[0]:8.4f} {v[1]:8.4f} {v[2]:8.4f}   "
            f"{u[0]:7.3f} {u[1]:7.3f} {u[2]:7.3f}  {c['norm']:7.4f}"
        )
    click.echo(f"condition number of U: {d['condition_number']:.3f}")
