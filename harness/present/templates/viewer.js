// tsm-harness report viewer: flip between images, zoom (nearest neighbour), exposure, pixel read-out.
// Data: window.TSMH_VIEWER_DATA[key] (images/<tag>.viewer.js). No network, no libraries.
(function () {
  "use strict";
  var errors = [];
  window.addEventListener("error", function (e) { errors.push(String(e.message)); });
  var origError = console.error;
  console.error = function () { errors.push(Array.prototype.join.call(arguments, " ")); origError.apply(console, arguments); };

  var MAGMA = [[0,0,4],[29,17,71],[81,18,124],[131,38,129],[183,55,121],[231,82,99],[252,137,97],[254,196,136],[252,253,191]];
  function magma(t) {
    t = Math.min(Math.max(t, 0), 1) * (MAGMA.length - 1);
    var i = Math.min(Math.floor(t), MAGMA.length - 2), f = t - i, a = MAGMA[i], b = MAGMA[i + 1];
    return [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, a[2] + (b[2] - a[2]) * f];
  }
  // diverging (blue: below the reference, white: equal, red: above), for signed differences
  var COOLWARM = [[59,76,192],[124,159,249],[192,212,245],[242,242,242],[242,203,183],[238,133,105],[180,4,38]];
  function coolwarm(t) {
    t = Math.min(Math.max(t, 0), 1) * (COOLWARM.length - 1);
    var i = Math.min(Math.floor(t), COOLWARM.length - 2), f = t - i, a = COOLWARM[i], b = COOLWARM[i + 1];
    return [a[0] + (b[0] - a[0]) * f, a[1] + (b[1] - a[1]) * f, a[2] + (b[2] - a[2]) * f];
  }
  function mapped(kind) { return kind === "error" || kind === "signed"; }
  function srgb8(x) {
    x = Math.max(0, Math.min(1, x));
    return 255 * (x <= 0.0031308 ? 12.92 * x : 1.055 * Math.pow(x, 1 / 2.4) - 0.055);
  }
  function f32(b64) {
    var bin = atob(b64), u8 = new Uint8Array(bin.length);
    for (var i = 0; i < bin.length; i++) u8[i] = bin.charCodeAt(i);
    return new Float32Array(u8.buffer);
  }
  function fmt(v) { return Math.abs(v) >= 1e-3 || v === 0 ? v.toFixed(4) : v.toExponential(3); }
  function gradient(kind) {
    var stops = kind === "signed" ? COOLWARM : MAGMA;
    return "linear-gradient(to right," + stops.map(function (c, i) {
      return "rgb(" + c.join(",") + ") " + (100 * i / (stops.length - 1)) + "%"; }).join(",") + ")";
  }

  function Viewer(el, data) {
    var self = this;
    this.el = el; this.d = data; this.layer = 0; this.zoom = Math.max(1, Math.floor(384 / Math.max(data.w, data.h)));
    this.ev = 0;
    this.arrays = data.layers.map(function (l) { return f32(l.data); });
    this.coverage = f32(data.coverage);
    this.mask = data.mask ? f32(data.mask) : this.coverage;   // the pixels the metrics count
    this.last = null;                                          // the last pixel under the pointer
    this.refIndex = data.layers.findIndex(function (l) { return l.reference; });
    el.innerHTML = "";
    var bar = document.createElement("div"); bar.className = "vbtns"; el.appendChild(bar);
    this.buttons = data.layers.map(function (l, i) {
      var b = document.createElement("button"); b.type = "button";
      b.textContent = (i < 9 ? (i + 1) + " " : "") + l.name; b.title = l.label || l.name;
      b.addEventListener("click", function () { self.show(i); });
      bar.appendChild(b); return b;
    });
    var ctl = document.createElement("div"); ctl.className = "vctl";
    ctl.innerHTML = '<label>zoom <input type="range" min="1" max="16" step="1" class="vzoom"></label> ' +
      '<label>exposure (EV) <input type="range" min="-8" max="8" step="0.25" value="0" class="vev"></label> ' +
      '<span class="vevval">+0.00</span> <span class="vhelp">keys: 1-9 image, &larr; &rarr; cycle, + - zoom, [ ] exposure</span>';
    el.appendChild(ctl);
    this.zoomIn = ctl.querySelector(".vzoom"); this.zoomIn.value = this.zoom;
    this.evIn = ctl.querySelector(".vev"); this.evVal = ctl.querySelector(".vevval");
    this.zoomIn.addEventListener("input", function () { self.setZoom(+self.zoomIn.value); });
    this.evIn.addEventListener("input", function () { self.setEv(+self.evIn.value); });
    var wrap = document.createElement("div"); wrap.className = "vwrap"; el.appendChild(wrap);
    this.canvas = document.createElement("canvas"); this.canvas.width = data.w; this.canvas.height = data.h;
    this.canvas.setAttribute("role", "img");
    wrap.appendChild(this.canvas);
    this.cbar = document.createElement("div"); this.cbar.className = "vcbar"; el.appendChild(this.cbar);
    this.readout = document.createElement("div"); this.readout.className = "vread";
    this.readout.textContent = "move the pointer over the image for linear values"; el.appendChild(this.readout);
    this.wrap = wrap;
    this.canvas.addEventListener("mousemove", function (e) {
      var r = self.canvas.getBoundingClientRect();
      var x = Math.floor((e.clientX - r.left) / r.width * data.w), y = Math.floor((e.clientY - r.top) / r.height * data.h);
      // the pointer's place, in image pixels (fractional) and in the scrolled window: zoom keeps it still
      self.anchor = {ix: (e.clientX - r.left) / self.zoom, iy: (e.clientY - r.top) / self.zoom,
                     cx: e.clientX - wrap.getBoundingClientRect().left, cy: e.clientY - wrap.getBoundingClientRect().top};
      self.read(x, y);
    });
    this.canvas.addEventListener("wheel", function (e) {
      if (!e.ctrlKey && !e.altKey) return;   // plain wheel scrolls; ctrl/alt + wheel zooms about the pointer
      e.preventDefault();
      self.setZoom(self.zoom + (e.deltaY < 0 ? 1 : -1));
    }, {passive: false});
    el.tabIndex = 0;
    el.addEventListener("keydown", function (e) {
      var k = e.key;
      if (k >= "1" && k <= "9" && +k <= data.layers.length) self.show(+k - 1);
      else if (k === "ArrowRight") self.show((self.layer + 1) % data.layers.length);
      else if (k === "ArrowLeft") self.show((self.layer + data.layers.length - 1) % data.layers.length);
      else if (k === "+" || k === "=") self.setZoom(self.zoom + 1);
      else if (k === "-") self.setZoom(self.zoom - 1);
      else if (k === "]") self.setEv(self.ev + 0.5);
      else if (k === "[") self.setEv(self.ev - 0.5);
      else return;
      e.preventDefault();
    });
    this.setZoom(this.zoom);
    this.show(0);
  }
  Viewer.prototype.setZoom = function (z) {
    // keep the image point under the pointer (or, without one, at the window's centre) in place
    var w = this.wrap, a = this.anchor;
    if (!a && w) a = {cx: w.clientWidth / 2, cy: w.clientHeight / 2,
                      ix: (w.scrollLeft + w.clientWidth / 2) / this.zoom, iy: (w.scrollTop + w.clientHeight / 2) / this.zoom};
    this.zoom = Math.max(1, Math.min(16, z)); this.zoomIn.value = this.zoom;
    this.canvas.style.width = (this.d.w * this.zoom) + "px"; this.canvas.style.height = (this.d.h * this.zoom) + "px";
    if (w && a) {
      w.scrollLeft = a.ix * this.zoom - a.cx; w.scrollTop = a.iy * this.zoom - a.cy;
      this.anchor = {ix: a.ix, iy: a.iy, cx: a.cx, cy: a.cy};
    }
  };
  Viewer.prototype.setEv = function (ev) {
    this.ev = Math.max(-8, Math.min(8, ev)); this.evIn.value = this.ev;
    this.evVal.textContent = (this.ev >= 0 ? "+" : "") + this.ev.toFixed(2); this.draw();
  };
  Viewer.prototype.show = function (i) {
    this.layer = i;
    this.buttons.forEach(function (b, j) { b.classList.toggle("on", j === i); b.setAttribute("aria-pressed", j === i); });
    var l = this.d.layers[i];
    this.canvas.setAttribute("aria-label", l.name);
    this.canvas.dataset.layer = l.name;
    if (mapped(l.kind)) {
      var lo = l.range ? l.range[0] : 0, hi = l.range ? l.range[1] : 1;
      this.cbar.innerHTML = '<div class="vgrad" style="background:' + gradient(l.kind) + '"></div>' +
        '<div class="vticks"><span>' + lo + '</span><span>' + ((lo + hi) / 2) + '</span><span>' + hi + '</span></div>' +
        '<div class="vlabel">' + (l.label || l.name) + '; dimmed: pixels the metrics do not count (silhouette band)</div>';
    } else {
      this.cbar.innerHTML = '<div class="vlabel">linear radiance, tonemapped for display: sRGB of value x 2^(' +
        this.d.exposure_ev.toFixed(2) + ' + EV); the read-out gives the linear value</div>';
    }
    this.draw();
    if (this.last) this.read(this.last[0], this.last[1]);   // the read-out follows the image shown
  };
  Viewer.prototype.draw = function () {
    var l = this.d.layers[this.layer], a = this.arrays[this.layer], n = this.d.w * this.d.h;
    var ctx = this.canvas.getContext("2d"), img = ctx.createImageData(this.d.w, this.d.h), p = img.data;
    var s = Math.pow(2, this.d.exposure_ev + this.ev);
    for (var k = 0; k < n; k++) {
      var c;
      if (mapped(l.kind)) {
        var lo = l.range ? l.range[0] : 0, hi = l.range ? l.range[1] : 1, t = (a[k] - lo) / (hi - lo);
        c = this.coverage[k] > 0 ? (l.kind === "signed" ? coolwarm(t) : magma(t)) : [0, 0, 0];
        if (this.coverage[k] > 0 && !(this.mask[k] > 0)) c = [c[0] * 0.3, c[1] * 0.3, c[2] * 0.3];
      } else {
        c = [srgb8(a[3 * k] * s), srgb8(a[3 * k + 1] * s), srgb8(a[3 * k + 2] * s)];
      }
      p[4 * k] = c[0]; p[4 * k + 1] = c[1]; p[4 * k + 2] = c[2]; p[4 * k + 3] = 255;
    }
    ctx.putImageData(img, 0, 0);
  };
  Viewer.prototype.read = function (x, y) {
    if (x < 0 || y < 0 || x >= this.d.w || y >= this.d.h) return;
    this.last = [x, y];
    var k = y * this.d.w + x, l = this.d.layers[this.layer], a = this.arrays[this.layer];
    var v = mapped(l.kind) ? l.name + " " + fmt(a[k]) :
      l.name + " RGB " + fmt(a[3 * k]) + ", " + fmt(a[3 * k + 1]) + ", " + fmt(a[3 * k + 2]);
    var ri = this.refIndex;
    if (ri >= 0 && ri !== this.layer) {
      var r = this.arrays[ri];
      v += "; " + this.d.layers[ri].name + " RGB " + fmt(r[3 * k]) + ", " + fmt(r[3 * k + 1]) + ", " + fmt(r[3 * k + 2]);
    }
    this.readout.textContent = "pixel (" + x + ", " + y + "), coverage " + this.coverage[k].toFixed(2) +
      (this.mask[k] > 0 ? "" : " (not counted by the metrics)") + ": " + v;
  };

  function init() {
    var data = window.TSMH_VIEWER_DATA || {}, viewers = [];
    var collapsedHeight = document.documentElement.scrollHeight;   // as a reader first sees the page
    if (location.hash === "#selftest")   // the self-test exercises every case: open them all
      Array.prototype.forEach.call(document.querySelectorAll("details"), function (d) { d.open = true; });
    Array.prototype.forEach.call(document.querySelectorAll(".viewer[data-key]"), function (el) {
      var d = data[el.dataset.key];
      if (!d) { el.textContent = "viewer data missing: images/" + el.dataset.key + ".viewer.js"; el.className += " missing"; errors.push("viewer data missing for " + el.dataset.key); return; }
      viewers.push(new Viewer(el, d));
    });
    if (location.hash === "#selftest") selftest(viewers, collapsedHeight);
  }

  // For the test suite: `chromium --headless --dump-dom index.html#selftest` reads the result.
  function selftest(viewers, collapsedHeight) {
    var res = {viewers: viewers.length, changed_on_click: 0, images: 0, broken_images: [], errors: errors,
               collapsed_height_px: collapsedHeight};
    viewers.forEach(function (v) {
      if (v.d.layers.length < 2) return;
      var before = v.canvas.toDataURL();
      v.buttons[1].click();
      if (v.canvas.toDataURL() !== before && v.canvas.dataset.layer === v.d.layers[1].name) res.changed_on_click++;
      v.read(Math.floor(v.d.w / 2), Math.floor(v.d.h / 2));
      if (v.readout.textContent.indexOf("RGB") < 0) errors.push("no read-out for " + v.el.dataset.key);
      // a key switch updates the read-out to the image now shown
      v.el.dispatchEvent(new KeyboardEvent("keydown", {key: "1"}));
      if (v.readout.textContent.indexOf(v.d.layers[0].name + " RGB") < 0) errors.push("read-out not updated on a key switch");
      else res.readout_follows_keys = (res.readout_follows_keys || 0) + 1;
      // zoom about a point keeps that point under it (where the zoomed image can scroll there)
      var Z = 16, cx = 300, cy = 250;
      v.setZoom(1); v.anchor = {ix: v.d.w / 2, iy: v.d.h / 2, cx: cx, cy: cy};
      v.setZoom(Z);
      var sx = Z * v.d.w / 2 - cx, sy = Z * v.d.h / 2 - cy;
      if (sx >= 0 && sy >= 0 && sx <= v.wrap.scrollWidth - v.wrap.clientWidth && sy <= v.wrap.scrollHeight - v.wrap.clientHeight) {
        var ix = (v.wrap.scrollLeft + cx) / v.zoom, iy = (v.wrap.scrollTop + cy) / v.zoom;
        if (Math.abs(ix - v.d.w / 2) > 0.5 || Math.abs(iy - v.d.h / 2) > 0.5) errors.push("zoom moved the point under the pointer: " + ix + ", " + iy);
        else res.zoom_keeps_point = (res.zoom_keeps_point || 0) + 1;
      } else res.zoom_check_skipped = (res.zoom_check_skipped || 0) + 1;   // too small to scroll
      v.anchor = null; v.setZoom(1);
      // an error map is dimmed where the metrics do not count
      var ei = v.d.layers.findIndex(function (l) { return l.kind === "error"; });
      if (ei >= 0) {
        var dim = 0, n = v.d.w * v.d.h;
        for (var q = 0; q < n; q++) if (v.coverage[q] > 0 && !(v.mask[q] > 0)) dim++;
        res.masked_pixels = (res.masked_pixels || 0) + dim;
      }
      v.buttons[0].click();
    });
    Array.prototype.forEach.call(document.images, function (im) {
      res.images++;
      if (!(im.complete && im.naturalWidth > 0)) res.broken_images.push(im.getAttribute("src"));
    });
    var pre = document.createElement("pre"); pre.id = "tsmh-selftest"; pre.textContent = JSON.stringify(res);
    document.body.appendChild(pre);
  }
  if (document.readyState === "complete") init(); else window.addEventListener("load", init);
})();
