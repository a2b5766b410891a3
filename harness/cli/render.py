"""`tsmh variants`, `render`, `export-mitsuba` and `profiles`: one scene or one medium at a time."""
from __future__ import annotations

from pathlib import Path

import click
import numpy as np

from harness.cli.base import main
from harness.cli.options import PositiveFinite, _coverage, _rgb
from harness.core.errors import HarnessError


@main.command("variants")
@click.option("--all-settings", is_flag=True, help="print every setting, not only what differs from paper")
@click.option("--file", "files", multiple=True, type=click.Path(),
              help="instead: validate and show variant TOML file(s) (exit 2 naming the key when invalid)")
def variants_cmd(all_settings, files):
    """List the TSM variants: what each trades and how it differs from `paper` (the default).
    Your own: a TOML file with a [variant] table of switches, accepted wherever a variant name
    is (`--variants paper,./mine.toml`, suites); see README "Validate your own method"."""
    from tsm_gl import variant_files
    from tsm_gl.variants import TRADES, VARIANTS

    if files:
        for f in files:
            v = variant_files.load(f)
            d = v.settings() if all_settings else v.differences()
            d.pop("name", None)
            diff = ", ".join(f"{k}={val}" for k, val in d.items()) or "(the same settings as paper)"
            click.echo(f"{f}: ok: variant {v.name} ({variant_files.content_hash(v)[:12]})\n   {diff}")
        return
    for v in VARIANTS.values():
        d = v.settings() if all_settings else v.differences()
        d.pop("name", None)
        diff = ", ".join(f"{k}={val}" for k, val in d.items()) or "(the reference settings)"
        click.echo(f"{v.name:20s} {TRADES.get(v.name, '')}\n{'':20s}   {diff}")


def _render_mitsuba(scene, spp, time_budget, target_noise, fresh, force, paths, seed=0):
    """The path-traced reference under the options' budget: with --target-noise or --time-budget
    and no explicit --spp (spp None), they decide, whichever comes first."""
    from harness.core import settings
    from harness.reference import mitsuba

    if spp is None:
        spp = 1 << 30 if (target_noise is not None or time_budget is not None) else settings.REFERENCE_SPP
    budget = mitsuba.Budget(spp=spp, seconds=time_budget, target_noise=target_noise, seed=seed)
    mitsuba.check_request(scene, budget, force)
    return mitsuba.render(scene, budget, cache="fresh" if fresh else "use", progress=True, path_classes=paths)


@main.command("render")
@click.argument("scene_file", type=click.Path())
@click.option("--renderer", type=click.Choice(["tsm", "dipole", "mitsuba"]), default="tsm", show_default=True, help="tsm (milliseconds), dipole (its exact integral, seconds), mitsuba (the path-traced reference)")
@click.option("--variant", default="paper", show_default=True, help="TSM variant (`tsmh variants`)")
@click.option("--material", help="override the scene's material with a Jensen preset")
@click.option("--spp", type=click.IntRange(min=2), default=__import__("harness.core.settings", fromlist=["x"]).REFERENCE_SPP,
              show_default=True, help="mitsuba: sample budget (at least 2: the variance needs two independent passes)")
@click.option("--time-budget", type=PositiveFinite(), help="mitsuba: seconds budget; without --spp it runs until "
              "this or --target-noise, whichever comes first (the default --spp no longer caps it)")
@click.option("--target-noise", type=PositiveFinite(), help="mitsuba: stop at this relative noise (e.g. 0.01); "
              "dipole: add rounds of batches until it (16 rounds at most)")
@click.option("--samples", type=click.IntRange(min=0),
              help="dipole: area-uniform surface samples per half (default: chosen by the object's size; 0: none)")
@click.option("--probes", type=click.IntRange(min=0),
              help="dipole: probes per pixel per half (default: chosen by the object's size; with --samples: MIS)")
@click.option("--profile", type=click.Choice(list(__import__("harness.physics.profiles", fromlist=["x"]).NAMES)),
              default="dipole", show_default=True,
              help="dipole: the diffusion profile in Rd's role (`tsmh profiles` shows them)")
@click.option("--straight-path", type=click.Choice(["through_anything", "inside_only"]), default="through_anything",
              show_default=True, help="dipole: keep every (x_in, x_out) pair, or only those whose segment stays inside")
@click.option("-o", "--output", type=click.Path(), default="out.exr", show_default=True, help="the linear EXR to write (RGBA, A = coverage); a JSON sidecar goes beside it")
@click.option("--png", is_flag=True, help="also write a tonemapped PNG preview")
@click.option("--fresh", is_flag=True, help="mitsuba: ignore a cached reference and render anew (the cache is replaced)")
@click.option("--force", is_flag=True, help="do what is refused otherwise: replace files beside -o that the harness "
              "did not write (a JSON that is not a sidecar); mitsuba: run a request estimated to take more than a day")
@click.option("--single-scattering", "single", is_flag=True,
              help="dipole: add the single-scattering term under the TSM's model (Jensen 2001 along the refracted "
                   "view ray, the light's path from the first lit surface; deterministic): the exact integral of "
                   "what the paper_single variant adds")
@click.option("--paths", is_flag=True,
              help="mitsuba: also the image split into light-path classes that add up to it (single, multiple, "
                   "internal_reflection, reentry): OUT.paths.exr and OUT.paths.var.exr, channels <class>.R/.G/.B. "
                   "An index-matched scene is then rendered by the refracted-NEE integrator at eta = 1")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="mitsuba: 0 renders (or reuses) the reference; another value an independent replica with passes "
                   "of its own (its own cache entry; the sidecar's replica_seed)")
def render_cmd(scene_file, renderer, variant, material, spp, time_budget, target_noise, samples, probes, profile,
               straight_path, output, png, fresh, force, single, paths, seed):
    """Render SCENE_FILE; writes OUT.exr and OUT.json (mitsuba and dipole also OUT.var.exr;
    mitsuba with --paths also OUT.paths.exr and OUT.paths.var.exr)."""
    from harness.core import images
    from harness.core.errors import HarnessError
    from harness.scene import spec

    ctx = click.get_current_context()
    if renderer != "tsm" and ctx.get_parameter_source("variant") == click.core.ParameterSource.COMMANDLINE:
        raise HarnessError(f"--variant {variant}: variants are TSM settings; the {renderer} renderer has none "
                           "(drop --variant, or use --renderer tsm)")
    if renderer != "dipole" and ctx.get_parameter_source("profile") == click.core.ParameterSource.COMMANDLINE:
        raise HarnessError(f"--profile {profile}: profiles are the straight-path integrator's; use --renderer dipole "
                           "(the path tracer has none: it is the physics)")
    if single and renderer != "dipole":
        raise HarnessError(f"--single-scattering: the straight-path integrator's term; use --renderer dipole "
                           "(the TSM has it as --variant paper_single; the path tracer has every path)")
    if paths and renderer != "mitsuba":
        raise HarnessError(f"--paths: light-path classes are the path tracer's; use --renderer mitsuba "
                           f"(the {renderer} renderer has no paths to split)")
    if not str(output).lower().endswith(".exr"):
        raise HarnessError(f"-o {output}: renders are linear radiance and are written as OpenEXR; name the "
                           "output *.exr (add --png for a tonemapped preview beside it)")
    _check_outputs(Path(output), renderer, png, paths, force)
    scene = spec.load(scene_file)
    if material:
        scene = scene.with_material(material)
    if renderer == "tsm":
        import tsm_gl.renderer as tsm

        res = tsm.render(scene, variant)
        images.save_render(output, res.image, res.sidecar, png=png, coverage=_coverage(scene))
        click.echo(f"wrote {output}: {res.sidecar['frame_ms']:.1f} ms/frame (median), "
                   + ", ".join(f"{k} {v:.1f} ms" for k, v in res.sidecar["pass_ms"].items()))
        return
    if renderer == "dipole":
        from harness.reference import straight_path as integral

        if samples == 0 and probes == 0:
            raise HarnessError("--samples 0 --probes 0: the integrator needs one of them > 0")
        ref = integral.render(scene, samples, straight_path=straight_path, profile=profile, probes=probes,
                              target_noise=integral.NoiseTarget(target_noise, max_rounds=16) if target_noise else None)
        if single:
            ref = integral.with_single_scattering(scene, ref)
    else:
        explicit_spp = ctx.get_parameter_source("spp") == click.core.ParameterSource.COMMANDLINE
        ref = _render_mitsuba(scene, spp if explicit_spp else None, time_budget, target_noise, fresh, force, paths, seed)
    if paths:
        written = images.save_path_classes(output, ref.paths, ref.sidecar)
        click.echo(f"wrote {', '.join(map(str, written))}: " + _class_shares(ref))
    images.save_render(output, ref.mean, ref.sidecar, variance=ref.variance, png=png, coverage=_coverage(scene))
    click.echo(f"wrote {output}: {ref.sidecar['spp']} samples, {ref.sidecar['seconds']:.1f} s, "
               f"relative noise {ref.sidecar['relative_noise']:.2%}")


def _check_outputs(output: Path, renderer: str, png: bool, paths: bool, force: bool) -> None:
    """-o and the files derived from it (sidecar, variance, preview, path classes): writable, and
    none of them a file the harness did not write (unless --force)."""
    from harness.core import images, outputs
    from harness.core import fileio

    fileio.check_writable(output)
    derived = [images.variance_path(output)] if renderer != "tsm" else []
    derived += [output.with_suffix(".png")] if png else []
    derived += [images.paths_path(output), images.paths_path(output, True)] if paths else []
    outputs.check_render_outputs(output, derived, force)


def _class_shares(ref) -> str:
    """Each light-path class's share of the object's radiance per channel, for the user."""
    obj = ref.mean.max(-1) > 0
    total = np.maximum(ref.mean[obj].sum(0), 1e-300)
    parts = []
    for name, img in zip(ref.paths["names"], ref.paths["mean"]):
        share = img[obj].sum(0) / total
        parts.append(f"{name} " + "/".join(f"{100 * x:.1f}" for x in share) + "%")
    return "shares of the object's radiance (R/G/B): " + ", ".join(parts)


@main.command("export-mitsuba")
@click.argument("scene_file", type=click.Path())
@click.option("-o", "--output", type=click.Path(), required=True, help="the XML file; the mesh goes into meshes/ beside it")
@click.option("--material", help="override the scene's material with a Jensen preset")
@click.option("--spp", type=click.IntRange(min=1), default=__import__("harness.core.settings", fromlist=["x"]).REFERENCE_SPP,
              show_default=True, help="the sampler's sample_count")
def export_mitsuba(scene_file, output, material, spp):
    """Write SCENE_FILE as portable Mitsuba 3 XML (Mitsuba's own writer, the same conversion as
    the reference renderer): the mesh is copied beside it and referenced relatively, so the
    folder renders anywhere with `mitsuba OUTPUT`."""
    from harness.core import fileio
    from harness.reference import mitsuba
    from harness.scene import spec

    fileio.check_writable(Path(output))
    scene = spec.load(scene_file)
    if material:
        scene = scene.with_material(material)
    path, notes = mitsuba.export_xml(scene, Path(output), spp)
    click.echo(f"wrote {output} (mesh in {path.parent / 'meshes'})")
    for n in notes:
        click.echo(f"note: {n}")


@main.command("profiles")
@click.argument("preset", required=False)
@click.option("--sigma-s-prime", help="instead of PRESET: reduced scattering R,G,B in 1/mm")
@click.option("--sigma-a", help="instead of PRESET: absorption R,G,B in 1/mm")
@click.option("--eta", type=PositiveFinite(), help="relative index of refraction (default: the preset's)")
@click.option("--models", help="comma-separated profiles (default: all of dipole, better_dipole, pbd, cb15, exact)")
@click.option("--json", "json_out", type=click.Path(), help="write every profile's R(r) and totals as JSON")
@click.option("--png", "png_out", type=click.Path(), help="write the log-log plot of r R(r), profiles side by side")
def profiles_cmd(preset, sigma_s_prime, sigma_a, eta, models, json_out, png_out):
    """The ladder of diffusion profiles for one medium: R(r) and its total per channel.

    PRESET is a Jensen 2001 material (`Skin1`), or give --sigma-s-prime, --sigma-a and --eta.
    `exact` is the half-space by Monte Carlo (seconds to a minute per channel the first time,
    then cached). Prints each profile's total beside the exact one, and where the medium lies
    outside the profile's published validity."""
    from harness.core import fileio
    from harness.physics import materials, profiles as prof
    from harness.present import plots

    if preset and (sigma_s_prime or sigma_a):
        raise HarnessError("give PRESET or --sigma-s-prime/--sigma-a, not both")
    if preset:
        try:
            mat = materials.preset(preset)
        except KeyError as e:
            raise HarnessError(f"PRESET {preset}: {e.args[0]}") from None
        m = prof.Medium.of(mat, eta if eta is not None else mat.eta)
    elif sigma_s_prime and sigma_a:
        ss, sa = _rgb(sigma_s_prime, "--sigma-s-prime"), _rgb(sigma_a, "--sigma-a")
        if eta is None:
            raise HarnessError("--eta is required with --sigma-s-prime/--sigma-a (e.g. --eta 1.3)")
        if any(s + a <= 0 for s, a in zip(ss, sa)):
            raise HarnessError("--sigma-s-prime + --sigma-a must be > 0 in every channel (an empty medium has no profile)")
        m = prof.Medium(np.asarray(ss, float), np.asarray(sa, float), float(eta))
    else:
        raise HarnessError("give a PRESET (e.g. Skin1) or --sigma-s-prime R,G,B --sigma-a R,G,B --eta E")
    if not 1.0 <= m.eta <= 10.0:
        raise HarnessError(f"--eta {m.eta:g}: the profiles need a relative index in [1, 10]")
    try:
        names = prof.parse_models(models)
    except ValueError as e:
        raise HarnessError(f"--models: {e}") from None
    doc = prof.document(m, names)
    click.echo(f"{m.name}: albedo' {', '.join(f'{a:.4f}' for a in m.albedo_prime)}, eta {m.eta:g}")
    click.echo(f"  {'profile':<14} {'total R':>9} {'total G':>9} {'total B':>9}  notes")
    for d in doc["profiles"]:
        notes = "; ".join(d["outside_validity"]) or "-"
        click.echo(f"  {d['name']:<14} " + " ".join(f"{t:>9.4f}" for t in d["total"]) + f"  {notes}")
    if json_out:
        fileio.write_atomic(Path(json_out), fileio.json_text(doc))
        click.echo(f"wrote {json_out}")
    if png_out:
        plots.profiles_png(Path(png_out), doc["profiles"], m.name)
        click.echo(f"wrote {png_out}")
