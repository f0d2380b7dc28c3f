"""The HTML page of :mod:`evaluation.dense.viewer`: style and script inline, ``__TITLE__`` and ``__DATA__`` filled in.

Layers, bottom up: base canvas (buildings, roads), heat canvas (the
posterior of the current step), SVG overlay (tracks so far and the markers
``#estimate-marker``, ``#truth-marker``, ``#smoothed-marker``). Script errors
are counted in ``document.body.dataset.jsErrors`` (the browser test reads it).
"""

PAGE = r"""<!DOCTYPE html>
<html lang="en">
<head>
<meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>__TITLE__</title>
<style>
  :root { --truth: #1a9850; --estimate: #d7301f; --smoothed: #2166ac; --panel: #fbfaf7; }
  * { box-sizing: border-box; }
  html, body { margin: 0; height: 100%; font: 13px/1.35 system-ui, -apple-system, "Segoe UI", sans-serif;
               color: #222; background: #e9e6df; }
  body { display: flex; }
  #map { position: relative; flex: 1 1 auto; overflow: hidden; background: #f2efe9; cursor: grab; }
  #map.dragging { cursor: grabbing; }
  #map canvas, #map svg { position: absolute; left: 0; top: 0; width: 100%; height: 100%; }
  #panel { flex: 0 0 330px; padding: 12px 14px; background: var(--panel); border-left: 1px solid #cfc9bd;
           overflow-y: auto; }
  h1 { font-size: 15px; margin: 0 0 4px; word-break: break-all; }
  .info { color: #555; font-size: 12px; margin-bottom: 8px; }
  .info div { white-space: nowrap; overflow: hidden; text-overflow: ellipsis; }
  .controls { display: flex; gap: 6px; align-items: center; margin: 6px 0; }
  .controls button { font: inherit; padding: 2px 8px; }
  #step { width: 100%; margin: 6px 0 2px; }
  #step-label { font-weight: 600; font-size: 14px; }
  table.stats { border-collapse: collapse; width: 100%; margin: 6px 0; }
  table.stats td { padding: 2px 0; }
  table.stats td:last-child { text-align: right; font-variant-numeric: tabular-nums; }
  table.bits { border-collapse: separate; border-spacing: 4px; margin: 4px 0 8px -4px; }
  table.bits th { font-weight: normal; color: #555; text-align: left; padding-right: 6px; }
  table.bits td { width: 42px; height: 26px; text-align: center; border-radius: 4px; font-weight: 600;
                  border: 2px solid transparent; }
  td.b1 { background: #3b3b3b; color: #fff; }
  td.b0 { background: #e4e0d8; color: #777; }
  td.bx { background: transparent; color: #aaa; }
  td.mismatch { border-color: var(--estimate) !important; }
  .legend span { display: inline-block; margin-right: 10px; white-space: nowrap; }
  .sw { display: inline-block; width: 11px; height: 11px; border-radius: 50%; vertical-align: -1px;
        margin-right: 3px; }
  #error-chart { width: 100%; height: 110px; background: #fff; border: 1px solid #ddd6c8; }
  .muted { color: #777; font-size: 12px; }
</style>
</head>
<body>
<div id="map">
  <canvas id="base"></canvas>
  <canvas id="heat"></canvas>
  <svg id="overlay">
    <polyline id="truth-track" fill="none" stroke="var(--truth)" stroke-width="3" stroke-opacity="0.8"/>
    <polyline id="smoothed-track" fill="none" stroke="var(--smoothed)" stroke-width="2.5" stroke-opacity="0.8"/>
    <polyline id="estimate-track" fill="none" stroke="var(--estimate)" stroke-width="2" stroke-dasharray="5 3"/>
    <circle id="truth-marker" r="7" fill="var(--truth)" stroke="#fff" stroke-width="2"/>
    <circle id="smoothed-marker" r="6" fill="var(--smoothed)" stroke="#fff" stroke-width="2"/>
    <line id="estimate-heading" stroke="var(--estimate)" stroke-width="3" stroke-linecap="round"/>
    <circle id="estimate-marker" r="7" fill="var(--estimate)" stroke="#fff" stroke-width="2"/>
  </svg>
</div>
<div id="panel">
  <h1 id="title"></h1>
  <div class="info" id="info"></div>
  <div><span id="step-label"></span> <span class="muted" id="time-label"></span></div>
  <input type="range" id="step" min="0" max="0" value="0" step="1" aria-label="observation">
  <div class="controls">
    <button id="prev" title="previous (←)">&#9664;</button>
    <button id="play" title="play / pause (space)">play</button>
    <button id="next" title="next (→)">&#9654;</button>
    <button id="fit" title="fit the route">fit</button>
    <label><input type="checkbox" id="follow"> follow</label>
  </div>
  <table class="stats">
    <tr><td>error now</td><td id="error-now">–</td></tr>
    <tr><td>smoothed error now</td><td id="smoothed-error-now">–</td></tr>
    <tr><td>median error so far</td><td id="error-median">–</td></tr>
    <tr><td>steps within 5 m so far</td><td id="error-within">–</td></tr>
    <tr><td>posterior mass shown</td><td id="mass">–</td></tr>
  </table>
  <canvas id="error-chart"></canvas>
  <div class="muted">error (m, log scale) per observation; dashed: 5 m</div>
  <h3 style="margin:10px 0 0;font-size:13px">bits [front junction, right gap, back junction, left gap]</h3>
  <table class="bits" id="bits">
    <tr><th></th><th>F</th><th>R</th><th>B</th><th>L</th></tr>
    <tr id="bits-observed"><th>observed</th><td></td><td></td><td></td><td></td></tr>
    <tr id="bits-map"><th>map at estimate</th><td></td><td></td><td></td><td></td></tr>
  </table>
  <div class="legend">
    <span><i class="sw" style="background:var(--truth)"></i>truth</span>
    <span><i class="sw" style="background:var(--estimate)"></i>estimate</span>
    <span><i class="sw" style="background:var(--smoothed)"></i>smoothed</span>
    <span><i class="sw" style="background:linear-gradient(90deg,#ffe600,#ff2a00)"></i>posterior</span>
  </div>
  <p class="muted" id="roads-note"></p>
  <p class="muted">Drag to pan, wheel to zoom, ← → to step. Offline page written by mapfilter; map data
    &copy; OpenStreetMap contributors (ODbL) where drawn from OSM.</p>
</div>
<script id="trial-data" type="application/json">__DATA__</script>
<script>
"use strict";
(function () {
  var errors = [];
  function report(msg) { errors.push(String(msg)); document.body.dataset.jsErrors = String(errors.length);
                         document.body.dataset.jsErrorText = errors.join(" | "); }
  window.addEventListener("error", function (e) { report(e.message); });
  window.addEventListener("unhandledrejection", function (e) { report(e.reason); });
  document.body.dataset.jsErrors = "0";

  var D = JSON.parse(document.getElementById("trial-data").textContent);
  var N = D.n, KX = Math.cos(D.origin[0] * Math.PI / 180), M_PER_UNIT = D.q * D.m_per_deg;
  var $ = function (id) { return document.getElementById(id); };
  var mapEl = $("map"), base = $("base"), heat = $("heat"), svg = $("overlay");
  var view = { s: 1, cx: 0, cy: 0 }, step = 0, timer = null;

  // plane coordinates: units of D.q degrees, x scaled by cos(lat0) so that both axes are the same length
  function pt(arr, i) {
    if (!arr) return null;
    var x = arr[2 * i], y = arr[2 * i + 1];
    return (x === null || y === null || x === undefined) ? null : [x * KX, y];
  }
  function screen(p) {
    return [mapEl.clientWidth / 2 + (p[0] - view.cx) * view.s, mapEl.clientHeight / 2 - (p[1] - view.cy) * view.s];
  }
  function fit() {
    var lo = [Infinity, Infinity], hi = [-Infinity, -Infinity];
    function add(p) { if (!p) return; lo[0] = Math.min(lo[0], p[0]); lo[1] = Math.min(lo[1], p[1]);
                      hi[0] = Math.max(hi[0], p[0]); hi[1] = Math.max(hi[1], p[1]); }
    for (var i = 0; i < N; i++) { add(pt(D.estimate, i)); add(pt(D.truth, i)); add(pt(D.smoothed, i)); }
    if (D.posterior) D.posterior.forEach(function (a) {
      for (var j = 0; j + 2 < a.length; j += 3) add([a[j] * KX, a[j + 1]]);
    });
    if (!isFinite(lo[0])) { lo = [-1000, -1000]; hi = [1000, 1000]; }
    var w = Math.max(hi[0] - lo[0], 400), h = Math.max(hi[1] - lo[1], 400);  // at least ~45 m across
    view.cx = (lo[0] + hi[0]) / 2; view.cy = (lo[1] + hi[1]) / 2;
    view.s = 0.9 * Math.min(mapEl.clientWidth / w, mapEl.clientHeight / h);
    drawAll();
  }
  function sized(c) {
    var r = window.devicePixelRatio || 1, w = mapEl.clientWidth, h = mapEl.clientHeight;
    if (c.width !== Math.round(w * r) || c.height !== Math.round(h * r)) {
      c.width = Math.round(w * r); c.height = Math.round(h * r);
    }
    var g = c.getContext("2d"); g.setTransform(r, 0, 0, r, 0, 0); g.clearRect(0, 0, w, h); return g;
  }
  function path(g, arr, close) {
    var started = false;
    for (var i = 0; 2 * i + 1 < arr.length; i++) {
      var p = pt(arr, i); if (!p) continue; var q = screen(p);
      if (!started) { g.moveTo(q[0], q[1]); started = true; } else g.lineTo(q[0], q[1]);
    }
    if (close && started) g.closePath();
  }
  function drawBase() {
    var g = sized(base), pxPerM = view.s / M_PER_UNIT;
    g.fillStyle = "#d9d3c7"; g.strokeStyle = "#bdb5a6"; g.lineWidth = 0.7;
    D.buildings.forEach(function (b) { g.beginPath(); path(g, b, true); g.fill(); g.stroke(); });
    g.lineCap = "round"; g.lineJoin = "round";
    var w = Math.max(2, Math.min(14, 7 * pxPerM));
    [["#c3bbac", w + 2], ["#ffffff", w]].forEach(function (st) {
      g.strokeStyle = st[0]; g.lineWidth = st[1];
      D.roads.forEach(function (r) { g.beginPath(); path(g, r, false); g.stroke(); });
    });
  }
  function drawHeat() {
    var g = sized(heat);
    if (!D.posterior) return;
    var a = D.posterior[step], pxPerM = view.s / M_PER_UNIT, r = Math.max(3, Math.min(16, 2.5 * pxPerM));
    var order = [];
    for (var j = 0; j + 2 < a.length; j += 3) order.push(j);
    order.sort(function (x, y) { return a[x + 2] - a[y + 2]; });  // lightest first, heaviest on top
    order.forEach(function (j) {
      var t = a[j + 2] / 1000, q = screen([a[j] * KX, a[j + 1]]);
      var u = Math.sqrt(t);  // lift the tail a little so that a spread-out posterior stays visible
      g.fillStyle = "hsla(" + Math.round(55 * (1 - u)) + ",100%,50%," + (0.12 + 0.7 * u).toFixed(3) + ")";
      g.beginPath(); g.arc(q[0], q[1], r * (0.5 + 0.5 * u), 0, 2 * Math.PI); g.fill();
    });
  }
  function track(id, arr) {
    var el = $(id); if (!arr) { el.setAttribute("points", ""); return; }
    var out = [];
    for (var i = 0; i <= step; i++) { var p = pt(arr, i); if (p) { var q = screen(p); out.push(q[0].toFixed(1) + "," + q[1].toFixed(1)); } }
    el.setAttribute("points", out.join(" "));
  }
  function marker(id, arr) {
    var el = $(id), p = pt(arr, step);
    if (!p) { el.setAttribute("visibility", "hidden"); el.removeAttribute("data-lat"); return null; }
    var q = screen(p);
    el.setAttribute("visibility", "visible");
    el.setAttribute("cx", q[0].toFixed(1)); el.setAttribute("cy", q[1].toFixed(1));
    el.setAttribute("data-lat", (D.origin[0] + arr[2 * step + 1] * D.q).toFixed(7));
    el.setAttribute("data-lon", (D.origin[1] + arr[2 * step] * D.q).toFixed(7));
    el.setAttribute("data-step", String(step));
    return q;
  }
  function drawOverlay() {
    track("truth-track", D.truth); track("smoothed-track", D.smoothed); track("estimate-track", D.estimate);
    marker("truth-marker", D.truth); marker("smoothed-marker", D.smoothed);
    var q = marker("estimate-marker", D.estimate), hd = $("estimate-heading");
    if (q && D.heading && D.heading[step] !== null) {
      var a = D.heading[step] * Math.PI / 180;
      hd.setAttribute("x1", q[0]); hd.setAttribute("y1", q[1]);
      hd.setAttribute("x2", q[0] + 18 * Math.sin(a)); hd.setAttribute("y2", q[1] - 18 * Math.cos(a));
      hd.setAttribute("visibility", "visible");
    } else hd.setAttribute("visibility", "hidden");
  }
  function fmt(v) { return v === null || v === undefined ? "–" : (v < 10 ? v.toFixed(1) : v.toFixed(0)) + " m"; }
  function bitsRow(id, bits, other) {
    var cells = $(id).getElementsByTagName("td");
    for (var k = 0; k < 4; k++) {
      var b = bits ? bits[step][k] : null, o = other ? other[step][k] : null;
      cells[k].textContent = b === null ? "–" : b;
      cells[k].className = (b === null ? "bx" : "b" + b) + (b !== null && o !== null && b !== o ? " mismatch" : "");
    }
  }
  function drawPanel() {
    $("step-label").textContent = "observation " + (D.observations ? D.observations[step] : step + 1) + " / " +
      (D.n_observations || N) + (D.observations ? " (" + N + " shown)" : "");
    $("time-label").textContent = D.time && D.time[step] !== null ? "t = " + D.time[step].toFixed(1) + " s" : "";
    $("error-now").textContent = D.error ? fmt(D.error[step]) : "no truth";
    $("smoothed-error-now").textContent = D.smoothed_error ? fmt(D.smoothed_error[step]) : "–";
    if (D.error) {
      var so = D.error.slice(0, step + 1).filter(function (v) { return v !== null; }).sort(function (a, b) { return a - b; });
      var med = so.length ? (so.length % 2 ? so[(so.length - 1) / 2] : 0.5 * (so[so.length / 2 - 1] + so[so.length / 2])) : null;
      $("error-median").textContent = fmt(med);
      $("error-within").textContent = so.length ? (so.filter(function (v) { return v <= 5; }).length + " / " + so.length) : "–";
    }
    $("mass").textContent = D.posterior_mass ? (100 * D.posterior_mass[step]).toFixed(1) + " % in " +
      (D.posterior[step].length / 3) + " points" : "–";
    bitsRow("bits-observed", D.observed_bits, D.map_bits);
    bitsRow("bits-map", D.map_bits, D.observed_bits);
    drawChart();
  }
  function drawChart() {
    var c = $("error-chart"), r = window.devicePixelRatio || 1, w = c.clientWidth, h = c.clientHeight;
    c.width = Math.round(w * r); c.height = Math.round(h * r);
    var g = c.getContext("2d"); g.setTransform(r, 0, 0, r, 0, 0); g.clearRect(0, 0, w, h);
    if (!D.error) { g.fillStyle = "#999"; g.fillText("no ground truth", 8, 18); return; }
    var lo = Math.log(0.5), hi = Math.log(2000);
    function X(i) { return 4 + (w - 8) * (N > 1 ? i / (N - 1) : 0.5); }
    function Y(v) { return h - 4 - (h - 8) * (Math.log(Math.max(0.5, Math.min(2000, v))) - lo) / (hi - lo); }
    g.strokeStyle = "#999"; g.setLineDash([4, 3]); g.beginPath(); g.moveTo(0, Y(5)); g.lineTo(w, Y(5)); g.stroke();
    g.setLineDash([]);
    [[N - 1, "#d0ccc4"], [step, "#d7301f"]].forEach(function (st) {
      g.strokeStyle = st[1]; g.lineWidth = 1.6; g.beginPath(); var on = false;
      for (var i = 0; i <= st[0]; i++) { var v = D.error[i]; if (v === null) { on = false; continue; }
        if (!on) { g.moveTo(X(i), Y(v)); on = true; } else g.lineTo(X(i), Y(v)); }
      g.stroke();
    });
    g.strokeStyle = "#333"; g.beginPath(); g.moveTo(X(step), 0); g.lineTo(X(step), h); g.stroke();
  }
  function drawAll() { drawBase(); drawHeat(); drawOverlay(); }
  function setStep(i) {
    step = Math.max(0, Math.min(N - 1, i | 0));
    $("step").value = String(step);
    if ($("follow").checked) { var p = pt(D.estimate, step); if (p) { view.cx = p[0]; view.cy = p[1]; drawBase(); } }
    drawHeat(); drawOverlay(); drawPanel();
  }

  $("title").textContent = D.title;
  Object.keys(D.info).forEach(function (k) {
    var d = document.createElement("div"); d.textContent = k + ": " + D.info[k]; d.title = d.textContent;
    $("info").appendChild(d);
  });
  $("roads-note").textContent = D.roads_from === "graph" ? "Roads drawn through the map's locations (no OSM geometry given)." : "";
  var slider = $("step");
  slider.max = String(N - 1);
  slider.addEventListener("input", function () { setStep(parseInt(slider.value, 10)); });
  $("prev").addEventListener("click", function () { setStep(step - 1); });
  $("next").addEventListener("click", function () { setStep(step + 1); });
  $("fit").addEventListener("click", fit);
  $("follow").addEventListener("change", function () { setStep(step); });
  $("play").addEventListener("click", function () {
    if (timer) { clearInterval(timer); timer = null; $("play").textContent = "play"; return; }
    if (step >= N - 1) setStep(0);
    $("play").textContent = "pause";
    timer = setInterval(function () { if (step >= N - 1) { $("play").click(); } else setStep(step + 1); }, 400);
  });
  document.addEventListener("keydown", function (e) {
    if (e.target === slider) return;  // the slider steps itself
    if (e.key === "ArrowRight") setStep(step + 1);
    else if (e.key === "ArrowLeft") setStep(step - 1);
    else if (e.key === " ") { e.preventDefault(); $("play").click(); }
  });
  var drag = null;
  mapEl.addEventListener("mousedown", function (e) { drag = [e.clientX, e.clientY]; mapEl.classList.add("dragging"); });
  window.addEventListener("mouseup", function () { drag = null; mapEl.classList.remove("dragging"); });
  window.addEventListener("mousemove", function (e) {
    if (!drag) return;
    view.cx -= (e.clientX - drag[0]) / view.s; view.cy += (e.clientY - drag[1]) / view.s;
    drag = [e.clientX, e.clientY]; drawAll();
  });
  mapEl.addEventListener("wheel", function (e) {
    e.preventDefault();
    var rect = mapEl.getBoundingClientRect(), mx = e.clientX - rect.left, my = e.clientY - rect.top;
    var ux = view.cx + (mx - mapEl.clientWidth / 2) / view.s, uy = view.cy - (my - mapEl.clientHeight / 2) / view.s;
    view.s *= Math.exp(-e.deltaY * 0.0015);
    view.cx = ux - (mx - mapEl.clientWidth / 2) / view.s; view.cy = uy + (my - mapEl.clientHeight / 2) / view.s;
    drawAll();
  }, { passive: false });
  window.addEventListener("resize", function () { drawAll(); drawChart(); });
  fit();
  setStep(0);
  document.body.dataset.ready = "1";
})();
</script>
</body>
</html>
"""
