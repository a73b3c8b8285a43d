"""report.html: one self-contained, responsive page (images as data URIs,
click to enlarge)."""

from __future__ import annotations

import html
import re

from .assets import (
    _KIND_TEXT,
    _PER_LIGHT_HEAD,
    COLUMNS,
    LADDER_HEAD,
    MAP_SCALES,
    TIES_HEAD,
    WHITE_POINT_TEXT,
    _colour_bar_html,
    _fmt,
    _ladder_rows,
    _ms,
    _noise_text,
    _per_light_rows,
    _ties,
    _timing,
    _verdict,
    merged_results,
    timing_text,
)
from .recommend import recommendation_text

# ----------------------------------------------------------------- html


def _zoom(uri: str, full: str, alt: str, caption: str) -> str:
    return (
        f"<a class=zoom href='{html.escape(full)}' data-caption='{html.escape(caption)}'>"
        f"<img src='{uri}' alt='{html.escape(alt)}' loading=lazy></a>"
    )


_NUMERIC = re.compile(r"^[\s★]*([-+]?[\d.]+(e[-+]?\d+)?\s*%?(\s*\(.*\))?|–|PASS|FAIL)?\s*$")


def _is_numeric_column(rows, j: int) -> bool:
    cells = [re.sub(r"<[^>]+>", "", str(r[j])) for r in rows]
    return any(c.strip() for c in cells) and all(_NUMERIC.match(c) for c in cells)


def _html_table(head, rows, cls="") -> str:
    """A table in a sideways-scrolling box; text columns left-, numbers right-aligned."""
    left = [not _is_numeric_column(rows, j) for j in range(len(head))]
    a = [" class=t" if x else "" for x in left]
    h = "".join(f"<th{a[j]}>{c}</th>" for j, c in enumerate(head))
    body = "".join(
        "<tr>" + "".join(f"<td{a[j]}>{c}</td>" for j, c in enumerate(r)) + "</tr>" for r in rows
    )
    return (
        f"<div class=scroll><table{cls}><thead><tr>{h}</tr></thead>"
        f"<tbody>{body}</tbody></table></div>"
    )


def _html_scene(s: dict, sid: str, chart_uri: str, imgs: dict, data_uris: dict) -> str:
    r = s["reference"]
    w, h = s["resolution"]
    parts = [f"<section id='{sid}'><h2>{html.escape(s['scene'])}</h2>"]
    facts = [
        f"{w}×{h} pixels",
        f"reference: Mitsuba <code>direct</code>, one emitter at a time, pixel-centre rays, "
        f"{r['spp']} spp ({r['time_s']:.2f} s)",
        html.escape(_noise_text(s)),
        f"seed {s.get('seed', '–')}",
        f"content hash <code>{html.escape(str(s.get('content_hash', '–'))[:16])}</code>",
    ]
    if s.get("path"):
        facts.append(f"file <code>{html.escape(s['path'])}</code>")
    parts.append("<p class=facts>" + " · ".join(facts) + "</p>")
    parts.append(recommendations_html(s))
    parts.append(
        f"<p class=note>{html.escape(timing_text(s))}. {html.escape(WHITE_POINT_TEXT)}.</p>"
    )
    if s.get("failure_case"):
        parts.append(
            f"<p class=fc>Failure case: <b>{html.escape(s['failure_case'])}</b> — "
            f"expected: {html.escape(str(s.get('expectation')))}</p>"
        )
    if s.get("notes"):  # what the local model approximates or ignores in this scene
        parts.append("<p>Approximations: " + "; ".join(html.escape(n) for n in s["notes"]) + "</p>")
    if s.get("materials"):
        parts.append(
            "<p class=facts>Material mapping: "
            + "; ".join(
                f"<code>{html.escape(m['shape'])}</code>: {html.escape(str(m['mapping']))}"
                for m in s["materials"]
            )
            + "</p>"
        )
    layout_note = (
        "Numbers are the configurations of the table below; bars are the min–max "
        "time over the timing runs"
        if any(_timing(x)[2] > _timing(x)[1] for x in s["results"])
        else "Numbers are the configurations of the table below (no timing spread recorded)"
    )
    parts.append(
        "<figure class=chart>"
        + f"<a class=zoom href='{html.escape(imgs['chart'])}' data-caption='speed–accuracy "
        "chart'><picture><source media='(max-width: 700px)' "
        f"srcset='{data_uris['chart_narrow']}'><img src='{chart_uri}' "
        "alt='speed–accuracy chart'></picture></a>"
        + f"<figcaption>Speed vs accuracy (log–log). {layout_note}; orange: Mitsuba "
        "<code>direct</code> with all emitters at N spp; dashed: Pareto front; dotted: "
        "the reference's noise floor.</figcaption></figure>"
    )
    numbers = {x["label"]: i for i, x in enumerate(s["results"], 1)}
    key = [c for c in COLUMNS if c[0] in ("delta_e2000_mean", "flip_mean")]
    rest = [c for c in COLUMNS if c not in key]
    # key columns first (a phone shows them without scrolling); # stays in view
    head = ["#", "time [ms]<br><small>median (min–max)</small>"] + [h_ for _, h_ in key]
    head += ["configuration", "kind", "Pareto", TIES_HEAD] + [h_ for _, h_ in rest] + ["check"]
    rows = []
    for group in merged_results(s["results"]):
        x = group[0]
        v = _verdict(x)
        labels = "<br>".join(
            f"<b>{numbers[g['label']]}</b> <code>{html.escape(g['label'])}</code>" for g in group
        )
        if len(group) > 1:
            labels = f"<small>{len(group)} identical results:</small><br>" + labels
        med, _, spread = _ms(x).partition(" (")
        rows.append(
            [
                "<b>" + "=".join(str(numbers[g["label"]]) for g in group) + "</b>",
                med + (f"<br><small>({spread}</small>" if spread else ""),
            ]
            + [_fmt(x["metrics"].get(k)) for k, _ in key]
            + [
                labels,
                _KIND_TEXT.get(x.get("kind"), html.escape(str(x.get("kind")))),
                "★" if any(g.get("pareto") for g in group) else "",
                _ties(s, x),
            ]
            + [_fmt(x["metrics"].get(k)) for k, _ in rest]
            + [f"<span class={v.lower()}>{v}</span>" if v else ""]
        )
    parts.append("<h3>Configurations (numbers as on the chart)</h3>")
    parts.append(_html_table(head, rows, " class=results"))
    lad = s.get("mitsuba_ladder", [])
    if lad:
        parts.append("<h3>Mitsuba <code>direct</code> spp ladder (all emitters, one pass)</h3>")
        parts.append(_html_table(LADDER_HEAD, _ladder_rows(s)))
    pl = _per_light_rows(s)
    if pl:
        note, prow = pl
        for row, x in zip(prow, sorted(s["per_light"]["lights"], key=lambda x: -x["error_share"])):
            row[0] = f"<code>{html.escape(row[0])}</code>"
            row[5] = f"<span class=share style='--w:{100 * x['error_share']:.1f}%'>{row[5]}</span>"
        parts.append("<h3>Per-light breakdown</h3><p class=note>" + note + "</p>")
        parts.append(_html_table(_PER_LIGHT_HEAD, prow))
    # images: the reference once, then per configuration local | ΔE | ꟻLIP
    de_max, fl_max = MAP_SCALES["delta_e"][1], MAP_SCALES["flip"][1]
    parts.append(
        "<h3>Images</h3><p class=note>Click an image to enlarge it (pixels kept sharp; Esc "
        "closes). Error maps share one fixed scale across all configurations: "
        f"ΔE2000 0–{_fmt(de_max)}, ꟻLIP 0–{_fmt(fl_max)}; larger values show the top colour.</p>"
    )
    parts.append(
        "<div class=refrow><figure class=bars><figcaption>Colour bars of every map below"
        "</figcaption>"
        + _colour_bar_html("delta_e")
        + _colour_bar_html("flip")
        + "</figure><div class=controls><label>exposure <input type=range class=ev min=-8 "
        "max=8 step=0.5 value=0> <output class=evv>+0 EV</output></label> <label><input "
        "type=checkbox class=flicker> flicker A/B</label><p class=note>Click a local image "
        "to swap it with the reference (A/B); move over it for the pixel's radiance. "
        f"Reference: Mitsuba <code>direct</code>, {r['spp']} spp · "
        f"<a href='{html.escape(imgs['reference_exr'])}'>EXR</a> · "
        f"<a href='{html.escape(imgs['reference'])}'>PNG</a></p></div></div>"
        f"<img hidden class=rgbe id='{sid}-ref' alt='' src='{data_uris['reference_rgbe']}'>"
    )
    parts += _html_cards(s, sid, imgs, data_uris, numbers)
    parts.append("</div></section>")
    return "\n".join(parts)


def _html_cards(s: dict, sid: str, imgs: dict, data_uris: dict, numbers: dict) -> list[str]:
    """One card per distinct result: local (A, click flickers with the
    reference), the reference (B), the ΔE2000 and ꟻLIP maps, a pixel readout."""
    de_max, fl_max = MAP_SCALES["delta_e"][1], MAP_SCALES["flip"][1]
    parts = []
    de_cap = f"ΔE2000 map, colour bar 0–{_fmt(de_max)} (ΔE units)"
    fl_cap = f"ꟻLIP map, colour bar 0–{_fmt(fl_max)} (unitless)"
    parts.append("<div class=grid>")
    for group in merged_results(s["results"]):
        x = group[0]
        i = numbers[x["label"]]
        row, uris = imgs["rows"][i - 1], data_uris["rows"][i - 1]
        m = x["metrics"]
        label = html.escape(x["label"])
        also = "".join(
            f"<br><small>identical: <b>{numbers[g['label']]}</b> "
            f"<code>{html.escape(g['label'])}</code></small>"
            for g in group[1:]
        )
        parts.append(
            f"<article class=card><h4><b>{i}</b> <code>{label}</code>{also}</h4>"
            f"<p class=meta>ΔE2000 mean {_fmt(m['delta_e2000_mean'])} "
            f"(max {_fmt(row['de_max'])}) · mean ratio {_fmt(m.get('mean_ratio'))} · "
            f"ꟻLIP {_fmt(m['flip_mean'])} · {_ms(x)} ms · "
            f"<a href='{html.escape(x['exr'])}'>EXR</a></p><div class=quad>"
            f"<figure><canvas class='view ab' data-a='{sid}-{i}' data-b='{sid}-ref' "
            f"title='click: A/B'></canvas><img hidden class=rgbe id='{sid}-{i}' alt='' "
            f"src='{uris['local_rgbe']}'><noscript>"
            f"{_zoom(uris['local'], row['local'], 'local', f'{i} {label}: local')}</noscript>"
            "<figcaption class=which>A: local (click: reference)</figcaption></figure>"
            f"<figure><canvas class=view data-a='{sid}-ref'></canvas>"
            "<figcaption>B: reference</figcaption></figure>"
            "<figure>"
            + _zoom(uris["delta_e"], row["delta_e"], "ΔE2000 map", f"{i} {label}: {de_cap}")
            + f"<figcaption>ΔE2000 0–{_fmt(de_max)}</figcaption>"
            f"{_colour_bar_html('delta_e').split('<small')[0]}</figure>"
            "<figure>"
            + _zoom(uris["flip"], row["flip"], "ꟻLIP map", f"{i} {label}: {fl_cap}")
            + f"<figcaption>ꟻLIP 0–{_fmt(fl_max)}</figcaption>"
            f"{_colour_bar_html('flip').split('<small')[0]}</figure>"
            "</div><output class=px>pixel: –</output></article>"
        )
    return parts


def recommendations_html(s: dict, heading: bool = True) -> str:
    """The scene's recommendations as a list (report.json ``recommendations``)."""
    numbers = {x["label"]: i for i, x in enumerate(s["results"], 1)}
    items = "".join(
        f"<li>{html.escape(recommendation_text(rec, numbers.get(rec['label'])))}</li>"
        for rec in s.get("recommendations", [])
    )
    if not items:
        return ""
    title = (
        "<b>Recommended</b> (the cheapest configuration within each tolerance; speed-up: "
        "Mitsuba's ladder time interpolated (log–log) at the configuration's error)"
    )
    return f"<div class=rec>{title if heading else ''}<ul>{items}</ul></div>"


_CSS = """*{box-sizing:border-box}
body{font:15px/1.5 system-ui,sans-serif;margin:0 auto;padding:12px 16px;max-width:1400px;color:#222}
h1{font-size:1.5em;margin:.3em 0}h2{font-size:1.3em;margin:.6em 0 .2em;overflow-wrap:anywhere}
h3{font-size:1.05em;margin:1.2em 0 .3em}
h4{font-size:.95em;margin:0 0 .2em;overflow-wrap:anywhere}
nav{margin-bottom:8px}code{font-size:.92em;overflow-wrap:anywhere}
.facts,.note,.meta,figcaption{font-size:13px;color:#444}
.scroll{overflow-x:auto;max-width:100%;-webkit-overflow-scrolling:touch}
table{border-collapse:collapse;margin:6px 0 12px;font-size:12.5px}
td,th{border:1px solid #ccc;padding:3px 7px;text-align:right;white-space:nowrap}
th{background:#f4f4f4}td.t,th.t,.prov td{text-align:left}
.pass{color:#1a7f37;font-weight:bold}.fail{color:#c00;font-weight:bold}
figure{margin:0}figure.chart img{width:100%;height:auto;border:1px solid #ddd}
.fc{background:#fff6e0;padding:4px 8px}section{border-top:2px solid #444;margin-top:24px}
img{image-rendering:pixelated;max-width:100%}a.zoom{cursor:zoom-in;display:block}
.refrow{display:flex;flex-wrap:wrap;gap:16px;align-items:flex-start}
.refrow figure.ref{flex:0 1 420px}
.refrow figure.ref img{width:100%;height:auto;border:1px solid #ddd}
.refrow figure.bars{flex:1 1 260px;max-width:420px}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(min(100%,520px),1fr));gap:14px}
.card{border:1px solid #ddd;border-radius:4px;padding:8px}
.trio{display:grid;grid-template-columns:repeat(3,1fr);gap:6px}
.trio img{width:100%;height:auto;border:1px solid #ddd}
.trio figcaption{font-size:11.5px;line-height:1.25}
.cbar{margin:4px 0}.cbar .grad{height:10px;border:1px solid #999;background:GRADIENT}
.cbar .ticks{display:flex;justify-content:space-between;font-size:11px;color:#333}
.unit{display:block;font-size:11.5px;color:#555;margin-bottom:6px}
.share{display:inline-block;min-width:5em;
background:linear-gradient(to right,#f4a582 var(--w),transparent var(--w))}
#zoom{position:fixed;inset:0;background:rgba(0,0,0,.94);display:flex;flex-direction:column;
align-items:center;justify-content:center;z-index:9;cursor:zoom-out;padding:10px}
#zoom[hidden]{display:none}
#zoom img{width:auto;height:auto;max-width:96vw;max-height:88vh;min-width:min(96vw,70vh)}
#zoom p{color:#eee;font-size:14px;margin:6px}.zbar{width:min(96vw,480px)}.zbar .ticks{color:#eee}
.rec{background:#eef6ee;border:1px solid #9c9;border-radius:4px;padding:6px 10px;margin:8px 0}
.rec ul{margin:4px 0;padding-left:1.2em}.rec li{margin:2px 0}
table.results td:first-child,table.results th:first-child{position:sticky;left:0;background:#fff;
z-index:1}table.results th:first-child{background:#f4f4f4}
.quad{display:grid;grid-template-columns:repeat(4,1fr);gap:6px}
.quad img,.quad canvas{width:100%;height:auto;border:1px solid #ddd;image-rendering:pixelated}
canvas.ab{cursor:pointer}.quad figcaption{font-size:11.5px;line-height:1.25}
output.px{display:block;font:12px/1.3 ui-monospace,monospace;color:#333;min-height:2.6em}
.controls{flex:1 1 300px}.controls label{font-size:13px;margin-right:12px}
@media (max-width:600px){body{padding:8px}.trio{grid-template-columns:repeat(3,1fr)}
.quad{grid-template-columns:repeat(2,1fr)}}"""

_JS = """var LI={im:{},ev:0};
function liDecode(img){var w=img.naturalWidth,h=img.naturalHeight/2,
c=document.createElement('canvas');
c.width=w;c.height=2*h;var x=c.getContext('2d');x.drawImage(img,0,0);
var d=x.getImageData(0,0,w,2*h).data,f=new Float32Array(w*h*3),n=w*h;
for(var i=0;i<n;i++){var e=d[4*(i+n)];if(e){var s=Math.pow(2,e-136);
f[3*i]=(d[4*i]+.5)*s;f[3*i+1]=(d[4*i+1]+.5)*s;f[3*i+2]=(d[4*i+2]+.5)*s;}}return{w:w,h:h,f:f};}
function liSrgb(v){v=v<=0.0031308?12.92*v:1.055*Math.pow(v,1/2.4)-0.055;
return v<=0?0:v>=1?255:Math.round(v*255);}
function liDraw(cv){var id=cv.dataset.show==='b'?cv.dataset.b:cv.dataset.a,im=LI.im[id];
if(!im){var el=document.getElementById(id);if(!el||!el.complete)return;im=LI.im[id]=liDecode(el);}
cv.width=im.w;cv.height=im.h;var x=cv.getContext('2d'),o=x.createImageData(im.w,im.h),
k=Math.pow(2,LI.ev),n=im.w*im.h;for(var i=0;i<n;i++){o.data[4*i]=liSrgb(im.f[3*i]*k);
o.data[4*i+1]=liSrgb(im.f[3*i+1]*k);o.data[4*i+2]=liSrgb(im.f[3*i+2]*k);o.data[4*i+3]=255;}
x.putImageData(o,0,0);var f=cv.parentElement.querySelector('.which');if(f)f.textContent=
cv.dataset.show==='b'?'showing B: reference (click: local)':'A: local (click: reference)';}
function liAll(){document.querySelectorAll('canvas.view').forEach(liDraw);}
window.addEventListener('load',liAll);
document.addEventListener('input',function(e){if(e.target.classList.contains('ev')){
LI.ev=parseFloat(e.target.value);document.querySelectorAll('input.ev').forEach(function(r){
r.value=LI.ev;r.nextElementSibling.textContent=(LI.ev>=0?'+':'')+LI.ev+' EV';});liAll();}});
document.addEventListener('change',function(e){if(e.target.classList.contains('flicker')){
clearInterval(LI.t);document.querySelectorAll('input.flicker').forEach(function(c){
c.checked=e.target.checked;});if(e.target.checked)LI.t=setInterval(function(){
document.querySelectorAll('canvas.ab').forEach(function(cv){cv.dataset.show=
cv.dataset.show==='b'?'a':'b';liDraw(cv);});},500);}});
document.addEventListener('mousemove',function(e){
var cv=e.target.closest&&e.target.closest('canvas.view');
if(!cv)return;var a=LI.im[cv.dataset.a],b=LI.im[cv.dataset.b||cv.dataset.a];if(!a)return;
var r=cv.getBoundingClientRect(),x=Math.floor((e.clientX-r.left)/r.width*a.w),
y=Math.floor((e.clientY-r.top)/r.height*a.h);if(x<0||y<0||x>=a.w||y>=a.h)return;
function v(im){var i=3*(y*im.w+x);return[im.f[i],im.f[i+1],im.f[i+2]];}
function t(p){return p.map(function(q){return q.toPrecision(3);}).join(', ');}
var pa=v(a),out=cv.closest('article')||cv.closest('section');
var o=out&&out.querySelector('output.px');
if(!o)return;var s='x '+x+', y '+y+': A ('+t(pa)+')';if(b&&b!==a){var pb=v(b),
la=.2126*pa[0]+.7152*pa[1]+.0722*pa[2],lb=.2126*pb[0]+.7152*pb[1]+.0722*pb[2];
s+=' · B ('+t(pb)+') · A/B luminance '+(lb>0?(la/lb).toFixed(3):'–');}o.textContent=s;});
document.addEventListener('click',function(e){var cv=e.target.closest('canvas.ab');
if(cv){cv.dataset.show=cv.dataset.show==='b'?'a':'b';liDraw(cv);return;}
var a=e.target.closest('a.zoom');
var z=document.getElementById('zoom');if(a){e.preventDefault();z.querySelector('img').src=
a.querySelector('img').currentSrc||a.querySelector('img').src;z.querySelector('p').textContent=
a.dataset.caption||'';var b=a.parentElement.querySelector('.cbar');
z.querySelector('.zbar').innerHTML=b?b.outerHTML:'';z.hidden=false;}
else if(e.target.closest('#zoom')){z.hidden=true;}});document.addEventListener('keydown',
function(e){if(e.key==='Escape')document.getElementById('zoom').hidden=true;});"""
