"""The report's BTF viewer script (written to ``viewer/viewer.js``).

Kept as a Python string so it ships with the package like any module.  The
script reads ``window.BTF_VIEWER_DATA`` (see :mod:`mitsuba_btf.report.atlas`)
and, for the slider setting, computes the Eq. 6 distance to every stored
setting exactly as :func:`mitsuba_btf.directions.setting_distance` does (angles
in radians, azimuth differences wrapped to [-π, π)), keeps the ``m`` nearest
(ties: lower index first, as a stable argsort), weights them by Eq. 8
(``exp(-γ (d - d_min))``, normalised) and blends their tiles in linear light
(sRGB decode, weighted sum, sRGB encode) on a ``<canvas>``.

For scripted use and tests it defines ``window.btfViewer`` with ``ready``
(a promise resolved after the first render), ``state`` (the last target, tile
indices, BTF indices, distances and weights), ``set(vt, vp, lt, lp)`` and
``eq8(target)``; the state is also mirrored as JSON in the ``data-state``
attribute of ``#btf-viewer``.
"""

VIEWER_JS = r"""/* BTF viewer (mitsuba_btf.report): Eq. 6 distances, Eq. 8 weights, linear-light blend. */
(function () {
  "use strict";
  var root = document.getElementById("btf-viewer");
  if (!root) { return; }
  var statusEl = root.querySelector(".btf-status");
  var api = { ready: null, state: null };
  window.btfViewer = api;

  function setStatus(msg, isError) {
    if (!statusEl) { return; }
    statusEl.textContent = msg;
    statusEl.classList.toggle("error", !!isError);
  }

  var DATA = window.BTF_VIEWER_DATA;
  if (!DATA || !DATA.settings || !DATA.settings.length) {
    setStatus("The viewer data (viewer/btf-data.js) did not load.", true);
    api.ready = Promise.reject(new Error("BTF viewer data missing"));
    api.ready.catch(function () {});
    return;
  }

  var D2R = Math.PI / 180;
  var TWO_PI = 2 * Math.PI;
  var S = DATA.settings;
  var N = S.length;
  var M = Math.min(Math.max(DATA.m | 0, 1), N);
  var GAMMA = +DATA.gamma;
  var BETA = +DATA.beta;
  var TW = DATA.tile.w;
  var TH = DATA.tile.h;
  var SR = S.map(function (s) { return s.map(function (a) { return a * D2R; }); });
  var KEYS = ["vt", "vp", "lt", "lp"];

  /* --- Eq. 6 and Eq. 8, as mitsuba_btf.directions ------------------------------- */
  function wrapRad(a) {            /* numpy: mod(a + pi, 2 pi) - pi */
    var x = (a + Math.PI) % TWO_PI;
    if (x < 0) { x += TWO_PI; }
    return x - Math.PI;
  }

  function distance(t, s) {        /* t, s in radians */
    var d0 = t[0] - s[0], d1 = wrapRad(t[1] - s[1]);
    var d2 = t[2] - s[2], d3 = wrapRad(t[3] - s[3]);
    return Math.sqrt(d0 * d0 + d1 * d1 + BETA * (d2 * d2 + d3 * d3));
  }

  function eq8(target) {           /* target in degrees [vt, vp, lt, lp] */
    var tr = target.map(function (a) { return a * D2R; });
    var d = new Float64Array(N);
    var order = new Array(N);
    for (var i = 0; i < N; i++) { d[i] = distance(tr, SR[i]); order[i] = i; }
    order.sort(function (a, b) { return (d[a] - d[b]) || (a - b); });
    var tiles = order.slice(0, M);
    var dist = tiles.map(function (k) { return d[k]; });
    var e = dist.map(function (x) { return Math.exp(-GAMMA * (x - dist[0])); });
    var sum = e.reduce(function (a, b) { return a + b; }, 0);
    return { tiles: tiles, dist: dist, w: e.map(function (x) { return x / sum; }) };
  }

  /* --- sRGB <-> linear ----------------------------------------------------------- */
  var LUT = new Float64Array(256);
  for (var v = 0; v < 256; v++) {
    var c = v / 255;
    LUT[v] = c <= 0.04045 ? c / 12.92 : Math.pow((c + 0.055) / 1.055, 2.4);
  }

  function encode(x) {
    if (!(x > 0)) { return 0; }
    if (x >= 1) { return 255; }
    var s = x <= 0.0031308 ? 12.92 * x : 1.055 * Math.pow(x, 1 / 2.4) - 0.055;
    return Math.round(s * 255);
  }

  /* --- atlas ---------------------------------------------------------------------- */
  var sheetPixels = [];

  function tileOrigin(k) {
    var per = DATA.perSheet, sh = Math.floor(k / per), r = k % per;
    return { sheet: sh, x: (r % DATA.cols) * TW, y: Math.floor(r / DATA.cols) * TH };
  }

  function loadSheet(sheet) {
    return new Promise(function (resolve, reject) {
      var img = new Image();
      img.onload = function () {
        var cv = document.createElement("canvas");
        cv.width = sheet.width;
        cv.height = sheet.height;
        var g = cv.getContext("2d", { willReadFrequently: true });
        g.drawImage(img, 0, 0);
        resolve(g.getImageData(0, 0, sheet.width, sheet.height).data);
      };
      img.onerror = function () { reject(new Error("cannot decode atlas sheet " + sheet.file)); };
      img.src = sheet.src;
    });
  }

  function tileImageData(ctx, k) {
    var o = tileOrigin(k), px = sheetPixels[o.sheet], sw = DATA.sheets[o.sheet].width;
    var out = ctx.createImageData(TW, TH);
    for (var y = 0; y < TH; y++) {
      var src = ((o.y + y) * sw + o.x) * 4;
      out.data.set(px.subarray(src, src + TW * 4), y * TW * 4);
    }
    return out;
  }

  function blend(ctx, nb) {
    var acc = new Float64Array(TW * TH * 3);
    for (var k = 0; k < nb.tiles.length; k++) {
      var o = tileOrigin(nb.tiles[k]), px = sheetPixels[o.sheet];
      var sw = DATA.sheets[o.sheet].width, wk = nb.w[k];
      for (var y = 0; y < TH; y++) {
        var p = ((o.y + y) * sw + o.x) * 4, q = y * TW * 3;
        for (var x = 0; x < TW; x++, p += 4, q += 3) {
          acc[q] += wk * LUT[px[p]];
          acc[q + 1] += wk * LUT[px[p + 1]];
          acc[q + 2] += wk * LUT[px[p + 2]];
        }
      }
    }
    var out = ctx.createImageData(TW, TH);
    for (var i = 0, j = 0; i < acc.length; i += 3, j += 4) {
      out.data[j] = encode(acc[i]);
      out.data[j + 1] = encode(acc[i + 1]);
      out.data[j + 2] = encode(acc[i + 2]);
      out.data[j + 3] = 255;
    }
    ctx.putImageData(out, 0, 0);
  }

  /* --- page elements -------------------------------------------------------------- */
  var canvas = root.querySelector("#btf-canvas");
  canvas.width = TW;
  canvas.height = TH;
  var ctx = canvas.getContext("2d", { willReadFrequently: true });
  var mapCanvas = root.querySelector("#btf-map");
  var table = root.querySelector("#btf-weights tbody");
  var thumbs = root.querySelector("#btf-neighbours");
  var controls = KEYS.map(function (k) {
    return { range: root.querySelector("#btf-" + k), num: root.querySelector("#btf-" + k + "-num") };
  });

  function fmt(x, digits) { return (+x).toFixed(digits); }

  function target() { return controls.map(function (c) { return parseFloat(c.range.value); }); }

  function uniqueDirs(a, b) {
    var seen = {}, out = [];
    S.forEach(function (s) {
      var key = s[a] + "," + s[b];
      if (!seen[key]) { seen[key] = true; out.push([s[a], s[b]]); }
    });
    return out;
  }
  var VIEW_DIRS = uniqueDirs(0, 1);
  var LIGHT_DIRS = uniqueDirs(2, 3);

  function drawMap(t, nb) {
    if (!mapCanvas) { return; }
    var g = mapCanvas.getContext("2d"), W = mapCanvas.width, H = mapCanvas.height;
    var R = Math.min(W / 4, H / 2) - 18;
    var style = getComputedStyle(root);
    var ink = style.getPropertyValue("--muted").trim() || "#888";
    var fg = style.getPropertyValue("--fg").trim() || "#222";
    g.clearRect(0, 0, W, H);
    var disks = [
      { name: "view", dirs: VIEW_DIRS, a: 0, b: 1, color: "#2563eb" },
      { name: "light", dirs: LIGHT_DIRS, a: 2, b: 3, color: "#ea580c" }
    ];
    disks.forEach(function (disk, j) {
      var cx = W / 4 + j * W / 2, cy = H / 2 + 6;
      function proj(th, ph) {
        var r = th / 90 * R;
        return [cx + r * Math.cos(ph * D2R), cy - r * Math.sin(ph * D2R)];
      }
      g.strokeStyle = ink;
      g.lineWidth = 1;
      g.globalAlpha = 0.5;
      [30, 60, 90].forEach(function (th) {
        g.beginPath(); g.arc(cx, cy, th / 90 * R, 0, TWO_PI); g.stroke();
      });
      g.beginPath(); g.moveTo(cx - R, cy); g.lineTo(cx + R, cy);
      g.moveTo(cx, cy - R); g.lineTo(cx, cy + R); g.stroke();
      g.globalAlpha = 1;
      g.fillStyle = ink;
      g.font = "12px system-ui, sans-serif";
      g.textAlign = "center";
      g.fillText(disk.name, cx, 12);
      disk.dirs.forEach(function (d) {
        var p = proj(d[0], d[1]);
        g.beginPath(); g.arc(p[0], p[1], 1.6, 0, TWO_PI); g.fill();
      });
      g.fillStyle = disk.color;
      nb.tiles.forEach(function (k, i) {
        var s = S[k], p = proj(s[disk.a], s[disk.b]);
        g.globalAlpha = 0.35 + 0.65 * nb.w[i];
        g.beginPath(); g.arc(p[0], p[1], 2.5 + 5 * nb.w[i], 0, TWO_PI); g.fill();
      });
      g.globalAlpha = 1;
      var c = proj(t[disk.a], t[disk.b]);
      g.strokeStyle = fg;
      g.lineWidth = 2;
      g.beginPath(); g.arc(c[0], c[1], 10, 0, TWO_PI); g.stroke();
    });
  }

  function buildThumbs() {
    var out = [];
    for (var i = 0; i < M; i++) {
      var fig = document.createElement("figure");
      var cv = document.createElement("canvas");
      cv.width = TW;
      cv.height = TH;
      var cap = document.createElement("figcaption");
      fig.appendChild(cv);
      fig.appendChild(cap);
      if (thumbs) { thumbs.appendChild(fig); }
      out.push({ ctx: cv.getContext("2d"), cap: cap });
    }
    return out;
  }
  var thumbSlots = [];

  function showNeighbours(nb) {
    var rows = [];
    nb.tiles.forEach(function (k, i) {
      var s = S[k];
      rows.push("<tr><td class=\"num\">" + (i + 1) + "</td><td class=\"num\">" + DATA.index[k] +
        "</td><td class=\"num\">" + fmt(s[0], 2) + "°, " + fmt(s[1], 2) + "°</td><td class=\"num\">" +
        fmt(s[2], 2) + "°, " + fmt(s[3], 2) + "°</td><td class=\"num\">" + fmt(nb.dist[i], 4) +
        "</td><td class=\"num\">" + fmt(nb.w[i], 4) + "</td><td><span class=\"bar\" style=\"width:" +
        fmt(100 * nb.w[i], 1) + "%\"></span></td></tr>");
      var slot = thumbSlots[i];
      if (slot) {
        slot.ctx.putImageData(tileImageData(slot.ctx, k), 0, 0);
        slot.cap.textContent = "#" + DATA.index[k] + "  w = " + fmt(nb.w[i], 3);
      }
    });
    if (table) { table.innerHTML = rows.join(""); }
  }

  function update() {
    var t = target();
    var nb = eq8(t);
    blend(ctx, nb);
    showNeighbours(nb);
    drawMap(t, nb);
    controls.forEach(function (c) {
      if (document.activeElement !== c.num) { c.num.value = c.range.value; }
    });
    api.state = {
      target: t, tiles: nb.tiles, index: nb.tiles.map(function (k) { return DATA.index[k]; }),
      dist: nb.dist, w: nb.w
    };
    root.setAttribute("data-state", JSON.stringify(api.state));
    setStatus("Blend of the " + M + " nearest of " + N + " stored settings (Eq. 8, γ = " + GAMMA +
      " per radian, β = " + BETA + ").", false);
    return api.state;
  }

  function setAngles(vals) {
    vals.forEach(function (x, i) {
      if (x !== undefined && x !== null && isFinite(x)) { controls[i].range.value = String(x); }
    });
    return update();
  }

  function wire() {
    controls.forEach(function (c) {
      c.range.addEventListener("input", function () { c.num.value = c.range.value; update(); });
      c.num.addEventListener("input", function () {
        var x = parseFloat(c.num.value);
        if (isFinite(x)) { c.range.value = String(x); update(); }
      });
      c.num.addEventListener("change", function () { c.num.value = c.range.value; });
    });
    var snap = root.querySelector("#btf-snap");
    if (snap) {
      snap.addEventListener("click", function () {
        var s = S[eq8(target()).tiles[0]];
        setAngles(s);
        controls.forEach(function (c, i) { c.num.value = String(s[i]); });
      });
    }
  }

  api.eq8 = eq8;
  api.set = function (vt, vp, lt, lp) { return setAngles([vt, vp, lt, lp]); };
  setStatus("Loading " + N + " stored images…", false);
  api.ready = Promise.all(DATA.sheets.map(loadSheet)).then(function (px) {
    sheetPixels = px;
    thumbSlots = buildThumbs();
    wire();
    update();
    root.classList.add("ready");
    return api;
  });
  api.ready.catch(function (err) { setStatus("Viewer error: " + err.message, true); });
})();
"""
