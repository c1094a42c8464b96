// heatmpc dashboard: sortable tables, and a house's charts on one time axis (uPlot).
"use strict";

(function () {
  function sortable(table) {
    const heads = table.tHead ? Array.from(table.tHead.rows[0].cells) : [];
    heads.forEach(function (th, column) {
      th.addEventListener("click", function () {
        const numeric = th.dataset.type === "number";
        const ascending = th.dataset.order !== "asc";
        heads.forEach(function (h) { delete h.dataset.order; });
        th.dataset.order = ascending ? "asc" : "desc";
        const body = table.tBodies[0];
        const rows = Array.from(body.rows);
        rows.sort(function (a, b) {
          const x = a.cells[column].dataset.value || "";
          const y = b.cells[column].dataset.value || "";
          const order = numeric ? (parseFloat(x || "NaN") || 0) - (parseFloat(y || "NaN") || 0)
            : x.localeCompare(y);
          return ascending ? order : -order;
        });
        rows.forEach(function (row) { body.appendChild(row); });
      });
    });
  }

  function nowLine(nowS) {
    return {
      hooks: {
        draw: [function (u) {
          const x = Math.round(u.valToPos(nowS, "x", true));
          const ctx = u.ctx;
          ctx.save();
          ctx.strokeStyle = "#888";
          ctx.setLineDash([4, 4]);
          ctx.beginPath();
          ctx.moveTo(x, u.bbox.top);
          ctx.lineTo(x, u.bbox.top + u.bbox.height);
          ctx.stroke();
          ctx.restore();
        }],
      },
    };
  }

  // The time axis as the house's country writes the time: 24 hours ("06:00", "14.3."), or
  // 12 with am/pm. uPlot's table: [tick spacing s, format, then the formats of the first tick
  // of a new year, month, day, hour, minute, second, and whether to mark only those].
  function timeAxis(cycle) {
    if (cycle === "h12") {
      return undefined; // uPlot's own default: "12am", "4pm"
    }
    return [
      [3600 * 24 * 365, "{YYYY}", null, null, null, null, null, null, 1],
      [3600 * 24 * 28, "{MMM}", "\n{YYYY}", null, null, null, null, null, 1],
      [3600 * 24, "{D}.{M}.", "\n{YYYY}", null, null, null, null, null, 1],
      [3600, "{HH}:{mm}", "\n{D}.{M}.{YYYY}", null, "\n{D}.{M}.", null, null, null, 1],
      [60, "{HH}:{mm}", "\n{D}.{M}.{YYYY}", null, "\n{D}.{M}.", null, null, null, 1],
      [1, "{HH}:{mm}:{ss}", "\n{D}.{M}.{YYYY}", null, "\n{D}.{M}.", null, null, null, 1],
    ];
  }

  function charts(doc) {
    const s = doc.series;
    const x = doc.time_s;
    const width = function () {
      return Math.max(400, document.getElementById("charts").clientWidth - 10);
    };
    const common = function (title, unit, height) {
      return {
        title: title,
        width: width(),
        height: height,
        tzDate: function (ts) { return uPlot.tzDate(new Date(ts * 1e3), doc.time_zone); },
        cursor: { sync: { key: "house" } },
        scales: { x: { time: true, range: [x[0], x[x.length - 1]] } },
        axes: [{ label: "local time (" + doc.time_zone + ")", values: timeAxis(doc.hour_cycle) }, { label: unit }],
        plugins: [nowLine(doc.now_s)],
      };
    };
    const line = function (label, stroke, extra) {
      return Object.assign({ label: label, stroke: stroke, width: 1.5, spanGaps: false }, extra || {});
    };
    const made = {};
    made.temperature = new uPlot(
      Object.assign(common("Temperatures", "°C", 300), {
        series: [
          {},
          line("band low", "#3a7", { dash: [6, 3] }),
          line("band high", "#3a7", { dash: [6, 3] }),
          line("indoor measured", "#c22", { width: 2 }),
          line("indoor predicted", "#e90", { dash: [2, 2] }),
          line("indoor planned", "#e90", { width: 2 }),
          line("outdoor", "#37c"),
        ],
        bands: [{ series: [2, 1], fill: "rgba(50,170,120,0.08)" }],
      }),
      [x, s.t_low_c, s.t_up_c, s.t_in_measured_c, s.t_in_predicted_c, s.t_in_planned_c, s.t_out_c],
      document.getElementById("chart-temperature"),
    );
    made.heating = new uPlot(
      Object.assign(common("Heating power", "W", 220), {
        series: [
          {},
          line("commanded", "#c22", { paths: uPlot.paths.stepped({ align: 1 }) }),
          line("measured", "#555", { paths: uPlot.paths.stepped({ align: 1 }) }),
          line("planned", "#e90", { paths: uPlot.paths.stepped({ align: 1 }), dash: [4, 2] }),
        ],
      }),
      [x, s.q_heat_commanded_w, s.q_heat_measured_w, s.q_heat_planned_w],
      document.getElementById("chart-heating"),
    );
    made.error = new uPlot(
      Object.assign(common("ErrorS against its threshold", "K", 200), {
        series: [
          {},
          line("ErrorS", "#84c", { width: 2 }),
          line("threshold", "#c22", { dash: [6, 3] }),
        ],
      }),
      [x, s.error_s_k, s.error_threshold_k],
      document.getElementById("chart-error"),
    );
    window.addEventListener("resize", function () {
      Object.values(made).forEach(function (u) { u.setSize({ width: width(), height: u.height }); });
    });
    return made;
  }

  document.querySelectorAll("table.sortable").forEach(sortable);
  const data = document.getElementById("chart-data");
  if (data) {
    window.heatmpcCharts = charts(JSON.parse(data.textContent));
  }
})();
