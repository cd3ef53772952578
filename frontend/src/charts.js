// Bar charts with standard-deviation whiskers, as small SVGs (no chart library needed).

const NS = "http://www.w3.org/2000/svg";

function node(tag, attrs, text) {
  const n = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) n.setAttribute(k, v);
  if (text !== undefined) n.textContent = text;
  return n;
}

// bars: [{label, mean, sd}] (mean null: no data); top: the axis maximum (default: the data's)
export function barChart(title, bars, top) {
  const box = document.createElement("div");
  box.className = "chart";
  const h = document.createElement("h3");
  h.textContent = title;
  box.append(h);
  const W = 320, H = 200, left = 34, bottom = 56, plotH = H - bottom - 8;
  const svg = node("svg", { viewBox: `0 0 ${W} ${H}`, role: "img", "aria-label": title });
  const values = bars.filter((b) => b.mean !== null && b.mean !== undefined);
  const max = top || Math.max(1, ...values.map((b) => b.mean + (b.sd || 0))) * 1.1;
  for (const f of [0, 0.5, 1]) {
    const y = 8 + plotH * (1 - f);
    svg.append(node("line", { x1: left, x2: W - 4, y1: y, y2: y, stroke: "#e3e0da" }),
      node("text", { x: left - 4, y: y + 4, "text-anchor": "end", "font-size": 10, fill: "#5f5f5f" }, +(max * f).toFixed(1)));
  }
  const step = (W - left - 8) / Math.max(1, bars.length);
  bars.forEach((b, i) => {
    const x = left + 4 + i * step, w = Math.max(4, step * 0.65);
    if (b.mean !== null && b.mean !== undefined) {
      const y = 8 + plotH * (1 - b.mean / max);
      svg.append(node("rect", { x, y, width: w, height: 8 + plotH - y, fill: "#2f6fde", rx: 2 }));
      if (b.sd) {
        const y0 = 8 + plotH * (1 - Math.min(max, b.mean + b.sd) / max), y1 = 8 + plotH * (1 - Math.max(0, b.mean - b.sd) / max);
        svg.append(node("line", { x1: x + w / 2, x2: x + w / 2, y1: y0, y2: y1, stroke: "#1d1d1f" }));
      }
      svg.append(node("title", {}, `${b.label}: ${(+b.mean).toFixed(2)}${b.sd ? ` ± ${(+b.sd).toFixed(2)}` : ""}`));
    }
    svg.append(node("text", { x: x + w / 2, y: H - bottom + 14, "font-size": 9, fill: "#444", "text-anchor": "end",
      transform: `rotate(-35 ${x + w / 2} ${H - bottom + 14})` }, b.label));
  });
  if (!values.length) svg.append(node("text", { x: W / 2, y: H / 2, "text-anchor": "middle", fill: "#5f5f5f", "font-size": 12 }, "no answers yet"));
  box.append(svg);
  return box;
}
