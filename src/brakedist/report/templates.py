"""The report page's template (Jinja2, autoescaped) and its style sheet.

Kept as Python strings rather than package data files, so an installed wheel needs no
data files beside the code. Values from the run are escaped by the template; the tables
arrive as markup built (and escaped) by :mod:`brakedist.report.tables`.
"""

CSS = """
:root { --fg:#1d232a; --muted:#5b6570; --line:#dfe3e8; --accent:#2f5d8a; --bg:#ffffff;
        --warn:#fff4d6; --good:#e8f3ea; }
* { box-sizing: border-box; }
body { margin:0; background:#f4f6f8; color:var(--fg);
       font:15px/1.5 system-ui, -apple-system, "Segoe UI", Roboto, Helvetica, Arial, sans-serif; }
main { max-width:1100px; margin:0 auto; padding:24px 28px 60px; background:var(--bg); }
h1 { font-size:1.7em; margin:0.2em 0 0.1em; }
h2 { font-size:1.3em; margin:1.8em 0 0.4em; padding-top:0.4em; border-top:1px solid var(--line); }
h3 { font-size:1.05em; margin:1.2em 0 0.3em; }
p, li { max-width:75ch; }
.muted { color:var(--muted); }
nav { font-size:0.92em; margin:0.6em 0 1em; }
nav a { margin-right:1em; color:var(--accent); text-decoration:none; }
.banner { background:var(--warn); border-left:4px solid #e0a800; padding:8px 12px; margin:12px 0; }
.leak { background:#fdecec; border-left:4px solid #c44e52; padding:8px 12px; margin:10px 0; }
.headline { background:var(--good); border-left:4px solid #55a868; padding:8px 12px;
            margin:12px 0; }
figure { margin:14px 0 22px; }
figure img { display:block; max-width:100%; height:auto; margin:0 auto; }
figcaption { font-size:0.9em; color:var(--muted); margin-top:6px; max-width:90ch; }
.tablewrap { overflow-x:auto; }
table { border-collapse:collapse; font-size:0.86em; margin:8px 0; }
table#results-table { width:100%; }
th, td { padding:4px 8px; border-bottom:1px solid var(--line); text-align:right;
         white-space:nowrap; vertical-align:top; }
th { background:#eef1f4; position:sticky; top:0; }
td.l, th.l { text-align:left; }
td.note { white-space:normal; min-width:14ch; color:var(--muted); font-size:0.9em;
          text-align:left; }
td.paper { white-space:normal; max-width:16ch; }
tr.group td { background:#f7f8fa; font-weight:600; text-align:left; }
tr.kind-reference td { color:#44505c; font-style:italic; }
tr.kind-ours td.model { font-weight:600; }
tr.best td { background:var(--good); }
.pm { color:var(--muted); font-size:0.9em; }
details { margin:8px 0; }
summary { cursor:pointer; color:var(--accent); }
pre { background:#f6f8fa; padding:10px; overflow-x:auto; font-size:0.82em; max-height:420px; }
code { font-size:0.92em; }
"""

PAGE = """\
{%- macro figure(name, caption) -%}
{%- set png = figures.get(name) -%}
{%- if png is none -%}
<p class="muted" data-figure="{{ name }}">{{ caption }}</p>
{%- else -%}
<figure id="fig-{{ name }}" data-figure="{{ name }}"><img src="data:image/png;base64,\
{{- png | b64 }}" alt="{{ caption }}"><figcaption>{{ caption }}</figcaption></figure>
{%- endif -%}
{%- endmacro -%}
<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<link rel="icon" href="data:,">
<title>brakedist report: {{ profile }} profile</title>
<style>{{ css }}</style></head><body><main>
<h1>Emergency-braking distance: reproduction report</h1>
<p class="muted">Profile <b>{{ profile }}</b>, seed {{ res.get("seed", "?") }}, \
{{ (res.get("dataset") or {}).get("n_sessions", "?") }} sessions, run folder \
<code>{{ run_dir }}</code>. Reproducing Zhang &amp; Pourkand, \
“Emergency-braking Distance Prediction using Deep Learning”.</p>
<nav><a href="#results">Results</a><a href="#sweep">Length sweep</a>\
<a href="#curves">Learning curves</a><a href="#predictions">Predicted vs measured</a>\
<a href="#intervals">Intervals</a><a href="#errors">Errors by group</a><a href="#data">Data</a>\
<a href="#provenance">Provenance</a></nav>
{%- if res.get("profile_note") %}
<div class="banner">{{ res.profile_note }}.</div>
{%- endif %}
{%- if head.get("best_model") %}
<div class="headline">Our best model under the session protocol: \
<b>{{ head.best_model }}</b>, MAE {{ "%.2f" | format(head.best_session_mae_ft) }} ft
{%- if head.get("oracle_session_mae_ft") is number_ok -%}
; the oracle (exact speed and surface) reaches \
{{ "%.2f" | format(head.oracle_session_mae_ft) }} ft \
(ratio {{ "%.1f" | format(head.get("ratio_to_oracle", nan)) }})
{%- endif %}.</div>
{%- endif %}
<h2 id="results">Results</h2>
<p class="leak" id="leak"><b>The paper’s protocol leaks.</b> {{ res.get("leak", "") }}</p>
{{ tables.paper }}
<p class="muted">Test error in ft on the same test sessions, mean ± standard deviation \
over folds, per window unless noted. “paper (ft)” is the paper’s own test L1 \
(its protocol).</p>
{{ tables.results }}
<h2 id="fresh">Fresh sessions of the same car</h2>
{{ tables.fresh }}
<h2 id="robustness">Where it breaks</h2>
{{ tables.robustness }}
<h2 id="sweep">Window-length sweep</h2>
<p>The linear baseline trained at {{ (sweep.get("lengths") or []) | length }} window \
lengths; the length with the lowest validation MAE on the paper protocol is \
<b>{{ sweep.get("chosen_length") }}</b> samples (the paper chose \
{{ (res.get("paper") or {}).get("chosen_length", paper_length) }}). The model rows keep \
the paper's inputs ({{ paper_length }} samples in 1D, 10,000 in 2D) so they stay \
comparable with its figures.</p>
{{ figure("sweep", "Validation (solid) and test (dotted) MAE against window length for both "
  "protocols; stars mark the chosen length, the dashed line the paper’s %d." % paper_length) }}
<h2 id="curves">Learning curves</h2>
{{ figure("curves", "Train (solid) and validation (dashed) L1 per epoch, first fold of each "
  "protocol, per model.") }}
<h2 id="predictions">Predicted against measured distance</h2>
{{ figure("pred_vs_measured", "Every test window of every fold, coloured by surface; on the "
  "black identity line a prediction is exact. Labels are whole feet, hence the columns.") }}
<h2 id="intervals">Calibrated intervals</h2>
<p><b>A planner uses the upper bound.</b> Braking distance is a one-sided risk: what \
matters is how often the measured distance is at most the interval's upper end, the \
‘upper bound covers’ column.</p>
{{ tables.intervals }}
{%- if data.intervals and figures.get("intervals") %}
{{ figure("intervals", "90 %% intervals of %s's fold-%d model on each fresh session (no "
  "calibration saw them), half-widths calibrated per surface on the session folds' "
  "out-of-fold predictions: bar = median interval of its windows, dot = median prediction, "
  "cross = measured. A planner uses the upper bound." % (data.intervals.model,
  data.intervals.fold)) }}
{%- elif figures.get("intervals") %}
{{ figure("intervals", "90 % split-conformal intervals (calibrated on held-out sessions, per "
  "surface) of each test session: bar = median interval of its windows, dot = median "
  "prediction, cross = measured. A planner uses the upper bound.") }}
{%- endif %}
<h2 id="errors">Absolute error per speed class and surface</h2>
{{ figure("error_by_group", "Mean absolute error of test windows per surface and nominal speed "
  "class, for our best model and the paper’s models, per protocol.") }}
<h2 id="data">The data</h2>
{%- if data.data_note %}
<p class="banner">{{ data.data_note }}</p>
{%- else %}
<p>One window of {{ raw_window }} samples from the middle of the constant-speed span of the \
first session of each surface and speed class. Speeds used for the tones: \
{% for w in data.windows -%}
{{ w.surface }} {{ w.speed_class }} mph: {{ "%.2f" | format(w.speed_mps) }} m/s
{%- if not w.exact_speed %} (nominal){% endif %}{% if not loop.last %}, {% endif %}
{%- endfor %}.</p>
{{ figure("raw_windows", "Raw acceleration, three axes, in mg.") }}
{{ figure("spectra", "Welch spectra of the same windows. Marked: the wheel rate v/(2πr), the "
  "tread-pitch tone (pitches × wheel rate) and, on concrete, the tining tone v/12.7 mm, each "
  "from the session’s speed.") }}
{%- if data.oracle is not none %}
{{ figure("label_vs_oracle", "Simulated data: each session’s label against the braking "
  "distance expected at its exact speed and surface. The scatter is what no model can "
  "remove.") }}
{%- endif %}
{%- endif %}
<h2 id="provenance">Provenance</h2>
<h3>Data set</h3>
{{ tables.dataset }}
{{ tables.dataset_json }}
<h3>Run</h3>
{{ tables.run }}
{{ tables.config_json }}
<h3>Versions</h3>
{{ tables.versions }}
<h3>Timings</h3>
{{ tables.timings }}
<p class="muted">Report written {{ written }} in {{ "%.1f" | format(seconds) }} s by \
<code>brakedist</code>; the page is self-contained and opens offline.</p>
</main></body></html>
"""
