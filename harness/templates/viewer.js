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
  function gradient() {
    return "linear-gradient(to right," + MAGMA.map(function (c, i) {
      return "rgb(" + c.join(",") + ") " + (100 * i / (MAGMA.length - 1)) + "%"; }).join(",") + ")";
  }

  function Viewer(el, data) {
    var self = this;
    this.el = el; this.d = data; this.layer = 0; this.zoom = Math.max(1, Math.floor(384 / Math.max(data.w, data.h)));
    this.ev = 0;
    this.arrays = data.layers.map(function (l) { return f32(l.data); });
    this.coverage = f32(data.coverage);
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
    this.canvas.addEventListener("mousemove", function (e) {
      var r = self.canvas.getBoundingClientRect();
      var x = Math.floor((e.clientX - r.left) / r.width * data.w), y = Math.floor((e.clientY - r.top) / r.height * data.h);
      self.read(x, y);
    });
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
    this.zoom = Math.max(1, Math.min(16, z)); this.zoomIn.value = this.zoom;
    this.canvas.style.width = (this.d.w * this.zoom) + "px"; this.canvas.style.height = (this.d.h * this.zoom) + "px";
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
    if (l.kind === "error") {
      var lo = l.range ? l.range[0] : 0, hi = l.range ? l.range[1] : 1;
      this.cbar.innerHTML = '<div class="vgrad" style="background:' + gradient() + '"></div>' +
        '<div class="vticks"><span>' + lo + '</span><span>' + ((lo + hi) / 2) + '</span><span>' + hi + '</span></div>' +
        '<div class="vlabel">' + (l.label || l.name) + '</div>';
    } else {
      this.cbar.innerHTML = '<div class="vlabel">linear radiance, tonemapped for display: sRGB of value x 2^(' +
        this.d.exposure_ev.toFixed(2) + ' + EV); the read-out gives the linear value</div>';
    }
    this.draw();
  };
  Viewer.prototype.draw = function () {
    var l = this.d.layers[this.layer], a = this.arrays[this.layer], n = this.d.w * this.d.h;
    var ctx = this.canvas.getContext("2d"), img = ctx.createImageData(this.d.w, this.d.h), p = img.data;
    var s = Math.pow(2, this.d.exposure_ev + this.ev);
    for (var k = 0; k < n; k++) {
      var c;
      if (l.kind === "error") {
        var lo = l.range ? l.range[0] : 0, hi = l.range ? l.range[1] : 1;
        c = this.coverage[k] > 0 ? magma((a[k] - lo) / (hi - lo)) : [0, 0, 0];
      } else {
        c = [srgb8(a[3 * k] * s), srgb8(a[3 * k + 1] * s), srgb8(a[3 * k + 2] * s)];
      }
      p[4 * k] = c[0]; p[4 * k + 1] = c[1]; p[4 * k + 2] = c[2]; p[4 * k + 3] = 255;
    }
    ctx.putImageData(img, 0, 0);
  };
  Viewer.prototype.read = function (x, y) {
    if (x < 0 || y < 0 || x >= this.d.w || y >= this.d.h) return;
    var k = y * this.d.w + x, l = this.d.layers[this.layer], a = this.arrays[this.layer];
    var v = l.kind === "error" ? l.name + " " + fmt(a[k]) :
      l.name + " RGB " + fmt(a[3 * k]) + ", " + fmt(a[3 * k + 1]) + ", " + fmt(a[3 * k + 2]);
    var ri = this.refIndex;
    if (ri >= 0 && ri !== this.layer) {
      var r = this.arrays[ri];
      v += "; " + this.d.layers[ri].name + " RGB " + fmt(r[3 * k]) + ", " + fmt(r[3 * k + 1]) + ", " + fmt(r[3 * k + 2]);
    }
    this.readout.textContent = "pixel (" + x + ", " + y + "), coverage " + this.coverage[k].toFixed(2) + ": " + v;
  };

  function init() {
    var data = window.TSMH_VIEWER_DATA || {}, viewers = [];
    Array.prototype.forEach.call(document.querySelectorAll(".viewer[data-key]"), function (el) {
      var d = data[el.dataset.key];
      if (!d) { el.textContent = "viewer data missing: images/" + el.dataset.key + ".viewer.js"; el.className += " missing"; errors.push("viewer data missing for " + el.dataset.key); return; }
      viewers.push(new Viewer(el, d));
    });
    if (location.hash === "#selftest") selftest(viewers);
  }

  // For the test suite: `chromium --headless --dump-dom index.html#selftest` reads the result.
  function selftest(viewers) {
    var res = {viewers: viewers.length, changed_on_click: 0, images: 0, broken_images: [], errors: errors};
    viewers.forEach(function (v) {
      if (v.d.layers.length < 2) return;
      var before = v.canvas.toDataURL();
      v.buttons[1].click();
      if (v.canvas.toDataURL() !== before && v.canvas.dataset.layer === v.d.layers[1].name) res.changed_on_click++;
      v.read(Math.floor(v.d.w / 2), Math.floor(v.d.h / 2));
      if (v.readout.textContent.indexOf("RGB") < 0) errors.push("no read-out for " + v.el.dataset.key);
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
