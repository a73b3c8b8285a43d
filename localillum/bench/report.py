"""The benchmark report as readable text tables."""

from __future__ import annotations

from .scale import scale_tables

__all__ = ["format_report"]


def _fmt_t(t: float | None) -> str:
    if t is None:
        return "-"
    return f"{t * 1e3:.1f} ms" if t < 10 else f"{t:.2f} s"


def format_report(r: dict) -> str:
    """The report as readable text tables."""
    out = _header(r)
    for table in (
        _kernel_table,
        _light_loop_table,
        _specialization_table,
        _frame_table,
        _scaling_table,
        _memory_table,
        _pipeline_tables,
        _process_tables,
        scale_tables,
        _targets_table,
    ):
        out += table(r)
    out.append(f"\nelapsed {r['elapsed_s']:.0f} s")
    return "\n".join(out)


def _header(r: dict) -> list[str]:
    """The title lines: versions, machine, timing method."""
    m = r["machine"]
    return [
        f"localillum {r['localillum_version']} bench ({r['mode']}), variant {r['variant']}, "
        f"mitsuba {r['mitsuba_version']}, drjit {r['drjit_version']}",
        f"machine: {m['cpu_count']} CPUs ({m['cpu']}), {m['platform']}, "
        f"load average {m['load_average_start'][0]:.2f} -> {m.get('load_average_end', [0])[0]:.2f}",
        f"timings: median of {r['settings']['runs']} warm runs (full frame: "
        f"{r['settings']['frame_runs']}), candidates round-robin, dr.sync_thread()",
    ]


def _kernel_table(r: dict) -> list[str]:
    """The shading kernel alone, Dr.Jit vs NumPy, and its compile times."""
    out: list[str] = []
    out += ["", "shading kernel alone (synthetic G-buffer, mixed lights), warm"]
    out.append(
        f"{'pixels':>9} {'lights':>6} {'loop':>6} {'Dr.Jit':>10} {'ns/px·l':>8} "
        f"{'cold':>9} {'NumPy':>10} {'speed-up':>9} {'max rel':>9}"
    )
    for k in r["kernel"]:
        np_t = k.get("numpy_warm_s")
        ext = "*" if k.get("numpy_extrapolated") else " "
        out.append(
            f"{k['pixels']:>9} {k['lights']:>6} {k['light_loop']:>6} {_fmt_t(k['jit_warm_s']):>10} "
            f"{k['ns_per_pixel_light']:>8.2f} {_fmt_t(k['jit_cold_s']):>9} "
            f"{_fmt_t(np_t):>9}{ext} {k.get('speedup_vs_numpy', float('nan')):>8.1f}x "
            f"{k.get('max_rel_diff', float('nan')):>9.1e}"
        )
    out.append("  * NumPy timed on a strided pixel subset, scaled by the pixel ratio")
    if r.get("compile"):
        out.append("  compile from scratch (64x64, disk cache off), light_loop=auto:")
        out.append(
            "   "
            + ", ".join(
                f"{c['lights']}: {c['compile_s'] * 1e3:.0f} ms"
                for c in r["compile"]["rows"]
                if c["light_loop"] == "auto"
            )
        )
    return out


def _light_loop_table(r: dict) -> list[str]:
    """Unrolled vs symbolic light loops, and the policy between them."""
    out: list[str] = []
    out += ["", "light loops: unrolled vs symbolic loop (kernel G-buffer), warm and compile"]
    comp = {}
    for c in (r.get("compile") or {}).get("rows", []):
        comp[(c["light_loop"], c["lights"])] = c["compile_s"]
    out.append(
        f"{'lights':>6} {'unroll ns/px·l':>15} {'loop ns/px·l':>13} "
        f"{'unroll compile':>15} {'loop compile':>13}"
    )
    by = {(x["light_loop"], x["lights"]): x for x in r["light_loops"]}
    for c in sorted({x["lights"] for x in r["light_loops"]}):
        u, lp = by[("unroll", c)], by[("loop", c)]
        cu, cl = comp.get(("unroll", c)), comp.get(("loop", c))
        out.append(
            f"{c:>6} {u['ns_per_pixel_light']:>15.2f} {lp['ns_per_pixel_light']:>13.2f} "
            f"{_fmt_t(cu):>15} {_fmt_t(cl):>13}"
        )
    pol = r.get("light_loop_policy", {})
    out.append(
        f"  policy: unroll groups of <= {pol.get('unroll_max')} lights, else loop "
        f"({pol.get('loop_chunk')} lights per iteration, "
        f"{pol.get('loop_chunk_shadowed')} with shadow rays)"
    )
    return out


def _specialization_table(r: dict) -> list[str]:
    """Kernels specialized to the scene vs generic ones."""
    out: list[str] = []
    out += ["", "specialization: kernel for what the scene needs vs generic (same values)"]
    out.append(f"{'':44} {'special':>9} {'generic':>9} {'gain':>6} {'ops':>12} {'max diff':>9}")
    for s in r["specialization"]:
        out.append(
            f"{s['name']:44} {_fmt_t(s['specialized_s']):>9} {_fmt_t(s['generic_s']):>9} "
            f"{s['gain']:>5.2f}x {s['ops_specialized']:>5}/{s['ops_generic']:<6} "
            f"{s['max_rel_diff']:>9.1e}"
        )
    return out


def _frame_table(r: dict) -> list[str]:
    """The full frame against Mitsuba."""
    out: list[str] = []
    fr = r.get("frame")
    if fr:
        w, h = fr["resolution"]
        out += [
            "",
            f"full frame {w}x{h}, {fr['lights']} delta lights "
            f"({', '.join(fr['light_kinds'])}), 1 spp",
        ]
        out.append(f"{'':48} {'time':>10} {'rays/px':>8}")
        for row in fr["rows"]:
            out.append(f"{row['name']:48} {_fmt_t(row['time_s']):>10} {row['rays_per_pixel']:>8}")
        q = fr["ratios"]
        a = fr["accuracy"]
        out.append(
            f"  trace+shade vs Mitsuba equal quality: {q['noshadow_vs_equal']:.1f}x (no shadows), "
            f"{q['shadow_vs_equal']:.1f}x (shadows); shadows / Mitsuba 1-spp: "
            f"{q['shadow_over_single']:.2f}x"
        )
        out.append(
            f"  as called (render() with 8-layer read-back vs render_direct()): "
            f"{q['user_noshadow_vs_render_direct']:.1f}x, "
            f"{q['user_shadow_vs_render_direct']:.1f}x; "
            f"shadows / 1-spp {q['user_shadow_over_single']:.2f}x"
        )
        out.append(
            f"  local (shadows) vs equal-quality Mitsuba: max rel diff "
            f"{a['local_vs_equal_max_rel']:.1e}; "
            f"Mitsuba 1-spp all lights: rel. RMSE {a['single_pass_rel_rmse']:.2f} (noise)"
        )
    sf = r.get("small_frame")
    if sf:
        w, h = sf["resolution"]
        out += ["", f"small frame {w}x{h} (per-frame fixed cost), warm, interleaved"]
        out.append(f"{'':24} {'median':>10} {'IQR':>21} {'runs':>5} {'/ direct 4 spp':>15}")
        for row in sf["rows"]:
            iqr = f"{_fmt_t(row['q1_s'])}–{_fmt_t(row['q3_s'])}"
            out.append(
                f"{row['case']:24} {_fmt_t(row['median_s']):>10} {iqr:>21} {row['runs']:>5} "
                f"{row['ratio_vs_direct_4spp']:>14.2f}x"
            )
    return out


def _scaling_table(r: dict) -> list[str]:
    """ns per pixel·light over sizes and light counts; compile vs lights."""
    out: list[str] = []
    sc = r.get("scaling")
    if sc:
        out += ["", "scaling: ns per pixel·light (Dr.Jit, warm)"]
        sizes = sorted({x["width"] for x in sc["pixel_light"]})
        lights = sorted({x["lights"] for x in sc["pixel_light"]})
        cell = {(x["width"], x["lights"]): x["ns_per_pixel_light"] for x in sc["pixel_light"]}
        out.append(f"{'lights':>6} " + " ".join(f"{f'{s}²':>8}" for s in sizes))
        for c in lights:
            vals = [f"{cell[(s, c)]:>8.2f}" if (s, c) in cell else f"{'-':>8}" for s in sizes]
            out.append(f"{c:>6} " + " ".join(vals))
        if sc.get("compile"):
            out.append(
                "  compile vs lights (auto): "
                + ", ".join(
                    f"{c['lights']}: {c['compile_s'] * 1e3:.0f} ms ({c['kernels']} kernels)"
                    for c in sc["compile"]
                )
            )
        if r.get("compile", {}).get("frame"):
            out.append(
                "  frame compile from scratch: "
                + ", ".join(
                    f"shadows {'on' if f['shadows'] else 'off'} {f['compile_s'] * 1e3:.0f} ms"
                    for f in r["compile"]["frame"]
                )
            )
    return out


def _process_tables(r: dict) -> list[str]:
    """Whole processes: render vs Mitsuba, the sweep in one batch, start-up stages."""
    out: list[str] = []
    pr = r.get("process")
    if pr:
        w, h = pr["resolution"]
        sw, sh = pr["small_resolution"]
        out += [
            "",
            f"whole processes: {w}x{h}, {pr['spp']} spp, {pr['lights']} delta lights, shadows, "
            f"default layers; net = full minus {sw}x{sh}; median of {pr['runs']} interleaved runs",
        ]
        out.append(f"{'process':34} {'full':>9} {f'{sw}x{sh}':>9} {'net':>9} {'EXR':>9}")
        names = {
            "local": "localillum render",
            "mitsuba_equal": "Mitsuba direct, one emitter a time",
            "mitsuba_all": "Mitsuba direct, all emitters",
        }
        for x in pr["rows"]:
            out.append(
                f"{names[x['case']]:34} {_fmt_t(x['full_s']):>9} {_fmt_t(x['small_s']):>9} "
                f"{_fmt_t(x['net_s']):>9} {x['exr_bytes'] / 1e6:>7.2f}MB"
            )
        ra = pr["ratios"]

        def ratio(v):
            return "-" if v is None else f"{v:.2f}x"

        out.append(
            "  net: Mitsuba one emitter at a time / localillum "
            f"{ratio(ra['mitsuba_equal_over_local'])}, Mitsuba all emitters / localillum "
            f"{ratio(ra['mitsuba_all_over_local'])}; whole processes "
            f"{ratio(ra['whole_mitsuba_equal_over_local'])}"
        )
    bp = r.get("batch_process")
    if bp:
        w, h = bp["resolution"]
        mos = bp["marginal_over_single"]
        out += [
            "",
            f"sweep in whole processes: {bp['jobs']} exponents at {w}x{h}, shadows, median of "
            f"{bp['runs']}",
            f"  one batch {_fmt_t(bp['batch_s'])} (1 job: {_fmt_t(bp['batch_one_job_s'])}) vs "
            f"{bp['jobs']} render processes {_fmt_t(bp['renders_total_s'])}: {bp['gain']:.2f}x",
            f"  marginal per job {_fmt_t(bp['marginal_per_job_s'])} vs a single job's net "
            f"{_fmt_t(bp['single_job_net_s'])}: " + ("-" if mos is None else f"{mos:.2f}x"),
        ]
    st = r.get("startup")
    if st:
        w, h = st["resolution"]
        out += ["", f"start-up to the first pixel ({w}x{h}), median of {st['runs']} processes"]
        for s in st["stages"]:
            out.append(f"  {s['stage']:64} {_fmt_t(s['median_s']):>9}")
        out.append(f"  {'to the first pixel':64} {_fmt_t(st['to_first_pixel_s']):>9}")
    return out


def _memory_table(r: dict) -> list[str]:
    """Peak memory of a render, the refusal under --max-memory, the tiling."""
    out: list[str] = []
    mem = r.get("memory")
    if mem:
        w, h = mem["size"]
        out += [
            "",
            f"memory: {w}x{h} render (shadows) peak RSS {mem['peak_rss_gb']:.2f} GB "
            f"({mem['peak_rss_bytes'] / 2**30:.2f} GiB), {_fmt_t(mem['time_s'])} incl. compile",
        ]
        ref = mem.get("refusal")
        if ref:
            rw, rh = ref["size"]
            what = (
                "refused before rendering (exit 2)"
                if ref["status"] == 2
                else (f"exit status {ref['status']}")
            )
            out.append(
                f"  {rw}x{rh} under --max-memory {ref['limit_bytes'] / 2**30:.0f} GiB: {what} "
                f"in {_fmt_t(ref['time_s'])}, peak RSS {ref['peak_rss_bytes'] / 1e9:.2f} GB; "
                f"layers need {ref['estimated_output_bytes'] / 1e9:.1f} GB"
            )
        if mem.get("tiling"):
            t = mem["tiling"]
            out.append(
                f"  tiles {t['tiles']} x {t['tile_lanes']} lanes, {t['launches']} launches; "
                f"planned peak {t['estimated_peak_bytes'] / 1e9:.2f} GB over the base process"
            )
    return out


def _targets_table(r: dict) -> list[str]:
    """The CUDA run and the targets, pass or miss."""
    out: list[str] = []
    cu = r.get("cuda")
    if cu is not None:
        out += ["", "cuda_ad_rgb: " + (cu["skipped"] if "skipped" in cu else "see JSON 'cuda'")]
    out += ["", "targets"]
    for t in r["targets"]:
        mark = {True: "PASS", False: "MISS", None: "n/a "}[t["pass"]]
        val = "-" if t["measured"] is None else f"{t['measured']:.3g}"
        out.append(f"  [{mark}] {t['target']:66} measured {val:>8}  {t['note']}")
    return out


def _pipeline_tables(r: dict) -> list[str]:
    """The spp ladder, sweep, load counts and EXR tables (bench.pipeline)."""
    out: list[str] = []
    lad = r.get("spp_ladder")
    if lad:
        w, h = lad["resolution"]
        out += [
            "",
            f"spp ladder {w}x{h}, {lad['lights']} delta lights, {lad['film_filter']} film, "
            "shadows: render() (read-back incl.) vs Mitsuba direct one emitter at a time",
        ]
        out.append(
            f"{'spp':>5} {'local':>10} {'kernel':>10} {'read-back':>10} {'Mitsuba':>10} "
            f"{'speed-up':>9} {'cold':>7} {'ns/px·s':>8} {'rays':>10} {'local/rays':>10}"
        )
        for x in lad["rows"]:
            out.append(
                f"{x['spp']:>5} {_fmt_t(x['local_s']):>10} {_fmt_t(x['local_kernel_s']):>10} "
                f"{_fmt_t(x['local_readback_s']):>10} {_fmt_t(x['mitsuba_s']):>10} "
                f"{x['speedup']:>8.2f}x {x['speedup_cold']:>6.2f}x "
                f"{x['local_ns_per_pixel_sample']:>8.1f} {_fmt_t(x['rays_s']):>10} "
                f"{x['local_over_rays']:>9.2f}x"
            )
        out.append(
            "  rays: the primary rays and one ray_test per light alone (no shading, no layers)"
        )
        out.append(
            f"  image means agree to {lad['mean_rel_diff_at_top_spp']:.1e} (relative) at the "
            "top spp; time / (1-spp time x spp): "
            + ", ".join(f"{k}: {v:.2f}" for k, v in lad["time_per_spp_vs_1spp"].items())
        )
    sw = r.get("sweep")
    if sw:
        w, h = sw["resolution"]
        out += ["", f"sweep: {sw['jobs']} exponents of {sw['scene']} at {w}x{h}"]
        out.append(
            f"  one batch (in-process): cold {_fmt_t(sw['sweep_cold_s'])}, warm "
            f"{_fmt_t(sw['sweep_warm_s'])}; loads {sw['counts'].get('load_scene', 0)}, traces "
            f"{sw['counts'].get('trace', 0)}"
        )
        out.append(
            f"  {sw['jobs']} single-job batches (fresh processes): {_fmt_t(sw['singles_total_s'])}"
            f", start-up {_fmt_t(sw['startup']['median_s'])} each, net "
            f"{_fmt_t(sw['singles_net_s'])}"
        )
        out.append(
            f"  gain net of start-up: {sw['gain_cold']:.2f}x cold, {sw['gain_warm']:.2f}x warm"
        )
        if sw.get("load_average"):
            out.append(
                "  load average (start, after the cold batch, end): "
                + ", ".join(f"{x:.1f}" for x in sw["load_average"])
            )
        ts = sw.get("trace_share")
        if ts:
            out.append(
                f"  primary rays alone at {ts['spp']} spp: {_fmt_t(ts['primary_s'])} of "
                f"{_fmt_t(ts['frame_s'])} ({ts['share']:.0%}): the most a shared multi-sample "
                "G-buffer could save per configuration"
            )
    loads = r.get("loads")
    if loads:
        out += ["", "scene loads and traces per command (fresh process each)"]
        out.append(
            f"{'command':22} {'scenes':>6} {'loads':>6} {'traces':>7} {'status':>6} {'time':>9}"
        )
        for x in loads:
            out.append(
                f"{x['command']:22} {x['scenes']:>6} {x['load_scene']:>6} {x['trace']:>7} "
                f"{x['status']:>6} {_fmt_t(x['time_s']):>9}"
            )
    ex = r.get("exr")
    if ex:
        w, h = ex["resolution"]
        out += [
            "",
            f"read-back and EXR write per megapixel ({w}x{h}, {ex['channels']} float32 "
            f"channels): read-back {_fmt_t(ex['readback_s_per_mp'])}/MP",
        ]
        out.append(
            f"{'compression':>11} {'write/MP':>10} {'read/MP':>10} {'MB/MP':>7} {'ratio':>6} "
            f"{'lossless':>8}"
        )
        for x in ex["rows"]:
            mark = " (default)" if x["compression"] == ex["default"] else ""
            out.append(
                f"{x['compression']:>11} {_fmt_t(x['write_s_per_mp']):>10} "
                f"{_fmt_t(x['read_s_per_mp']):>10} {x['mb_per_mp']:>7.1f} {x['ratio']:>5.1f}x "
                f"{'yes' if x['lossless'] else 'no':>8}{mark}"
            )
        if ex.get("layer_sets"):
            out.append(f"  per layer set ({ex['default']}): size and write time")
            for x in ex["layer_sets"]:
                out.append(
                    f"  {x['layers']:>22} {x['channels']:>3} ch {x['mb_per_mp']:>7.2f} MB/MP "
                    f"{_fmt_t(x['write_s_per_mp']):>10}/MP  lossless "
                    f"{'yes' if x['lossless'] else 'no'}"
                )
    return out
