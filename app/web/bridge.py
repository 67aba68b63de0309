"""What viser does not report back: a hover or click on a Plotly sample, and which tab is open.

viser (1.1) draws Plotly figures and tab groups but sends no plot events and no tab changes to the
server. This module closes the gap with one small page script, placed by a GUI HTML element:

- on ``plotly_hover`` and ``plotly_click`` of any figure it writes ``t:<x>`` (the sample's time, s);
- on a click on a tab it writes ``tab:<title>``;

into one text field of the GUI (hidden by the script), the way a person typing would (the value setter
and an ``input`` event), so viser sends it to the server as an ordinary GUI update. :class:`Bridge`
parses the field and calls back. Without the script (scripts blocked), the field stays visible and
typing a time into it works the same.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

log = logging.getLogger("gta.app")

#: The label of the bridge's text field (the script finds the field by it).
FIELD_LABEL = "Jump to time (s)"

_SCRIPT = """
(function(){
if (window.__gtaBridge) return; window.__gtaBridge = true;
var LABEL = %(label)s, last = "", lastT = 0;
function field(){
  var labels = document.querySelectorAll("label");
  for (var i = 0; i < labels.length; i++) {
    if (labels[i].textContent.trim() === LABEL) {
      var el = document.getElementById(labels[i].htmlFor);
      if (el && el.tagName !== "INPUT") el = el.querySelector("input");
      if (!el) { var row = labels[i].parentElement; while (row && !row.querySelector("input")) row = row.parentElement;
                 el = row && row.querySelector("input"); }
      return [el, labels[i]];
    }
  }
  return [null, null];
}
function send(v){
  var f = field()[0]; if (!f || v === last) return; last = v;
  var set = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;
  set.call(f, v); f.dispatchEvent(new Event("input", {bubbles: true}));
}
function onPoint(ev){
  if (!ev || !ev.points || !ev.points.length) return;
  var now = Date.now(); if (ev.type !== "click" && now - lastT < 120) return; lastT = now;
  var x = Number(ev.points[0].x); if (isFinite(x)) send("t:" + x.toFixed(3));
}
setInterval(function(){
  var fl = field();
  if (fl[0] && !fl[0].__gtaHidden) {
    var row = fl[1]; while (row && !row.contains(fl[0])) row = row.parentElement;
    if (row) { row.style.display = "none"; fl[0].__gtaHidden = true; }
  }
  document.querySelectorAll(".js-plotly-plot").forEach(function(gd){
    if (gd.__gtaHooked || !gd.on) return; gd.__gtaHooked = true;
    gd.on("plotly_hover", function(e){ onPoint({type: "hover", points: e.points}); });
    gd.on("plotly_click", function(e){ onPoint({type: "click", points: e.points}); });
  });
  document.querySelectorAll("[role=tab]").forEach(function(tab){
    if (tab.__gtaHooked) return; tab.__gtaHooked = true;
    tab.addEventListener("click", function(){ send("tab:" + tab.textContent.trim()); });
  });
}, 400);
})();
"""


def script_html() -> str:
    """The GUI HTML that runs the page script (an image that fails to load runs it once)."""
    import json

    js = _SCRIPT % {"label": json.dumps(FIELD_LABEL)}
    js = " ".join(line.strip() for line in js.strip().splitlines())
    return f'<img src="data:," alt="" style="display:none" onerror="{js.replace(chr(34), "&quot;")}">'


class Bridge:
    """The text field the page script writes into, and the callbacks for what it writes.

    Args:
        gui: the client's GUI API.
        on_time: called with a time in seconds (a plot hover or click, or a time typed in the field).
        on_tab: called with the title of the tab the user opened.
    """

    def __init__(self, gui: Any, on_time: Callable[[float], None], on_tab: Callable[[str], None]) -> None:
        self.on_time = on_time
        self.on_tab = on_tab
        self.events = 0
        self.field = gui.add_text(FIELD_LABEL, "", hint="hover or click a plot sample to jump there")
        self.field.on_update(lambda _e: self.handle(str(self.field.value)))
        self.html = gui.add_html(script_html())

    def handle(self, value: str) -> None:
        """Parse ``t:<seconds>``, ``tab:<title>`` or a bare number of seconds."""
        value = value.strip()
        try:
            if value.startswith("tab:"):
                self.events += 1
                self.on_tab(value[4:].strip())
                return
            t = float(value[2:] if value.startswith("t:") else value)
        except ValueError:
            return
        self.events += 1
        self.on_time(t)
