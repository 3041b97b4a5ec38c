#!/usr/bin/env python3
"""Draws the cost-to-go V~ = E + v_bar of every candidate skeleton over time for one episode
of an eval stage's MCAP file (paper Fig. 3), as a self-contained SVG.

    python scripts/plot_cost_to_go.py FILE.mcap EPISODE OUT.svg [--shade STEPS]

EPISODE is the episode id of the `/episode` messages (`test-00014` at scene level).
`--shade STEPS` greys the first STEPS control steps (the scripted disturbance of the
`switching` mode: 20). The skeleton followed at each step is drawn thick.
"""

import json
import sys

from mcap.reader import make_reader

COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f"]


def read(path, episode):
    curves, followed, dt, t0 = {}, [], None, None
    current = None
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            msg = json.loads(message.data)
            if channel.topic == "/episode":
                current = msg["episode"]
            if current != episode:
                continue
            t = message.log_time * 1e-9
            if t0 is None:
                t0 = t
            if channel.topic == "/cost_to_go":
                for c in msg["candidates"]:
                    name = f"sk{c['skeleton']:02d} {c['actions']}"
                    curves.setdefault(name, []).append((t - t0, c["v"]))
            if channel.topic == "/phase":
                followed.append((t - t0, msg["skeleton"]))
    if not curves:
        sys.exit(f"no /cost_to_go messages for episode {episode} in {path}")
    return curves, followed


def svg(curves, followed, title, shade_steps, dt=0.1):
    w, h, left, bottom, top = 900, 420, 70, 40, 30
    pts = [p for c in curves.values() for p in c]
    x0, x1 = 0.0, max(x for x, _ in pts)
    y0, y1 = min(y for _, y in pts), max(y for _, y in pts)
    y1 = y1 if y1 > y0 else y0 + 1
    px = lambda x: left + (x - x0) / (x1 - x0 or 1) * (w - left - 20)
    py = lambda y: h - bottom - (y - y0) / (y1 - y0) * (h - bottom - top)
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h + 20 * len(curves)}" font-family="sans-serif" font-size="12">']
    out.append(f'<rect width="100%" height="100%" fill="white"/><text x="{left}" y="18" font-size="14">{title}</text>')
    if shade_steps:
        out.append(f'<rect x="{px(0)}" y="{top}" width="{px(shade_steps * dt) - px(0)}" height="{h - bottom - top}" fill="#ddd"/>')
        out.append(f'<text x="{px(0) + 4}" y="{top + 14}" fill="#555">scripted disturbance</text>')
    out.append(f'<line x1="{left}" x2="{left}" y1="{top}" y2="{h - bottom}" stroke="black"/>')
    out.append(f'<line x1="{left}" x2="{w - 20}" y1="{h - bottom}" y2="{h - bottom}" stroke="black"/>')
    for v in (y0, (y0 + y1) / 2, y1):
        out.append(f'<text x="{left - 6}" y="{py(v) + 4}" text-anchor="end">{v:.3f}</text>')
    for x in (0, x1 / 2, x1):
        out.append(f'<text x="{px(x)}" y="{h - bottom + 16}" text-anchor="middle">{x:.1f} s</text>')
    out.append(f'<text x="14" y="{(h - bottom) / 2}" transform="rotate(-90 14 {(h - bottom) / 2})">V~ = E + v_bar</text>')
    follow = dict(followed)
    for i, (name, c) in enumerate(sorted(curves.items())):
        colour = COLOURS[i % len(COLOURS)]
        sk = int(name[2:4])
        line = " ".join(f"{px(x):.1f},{py(y):.1f}" for x, y in c)
        out.append(f'<polyline fill="none" stroke="{colour}" stroke-width="1.5" points="{line}"/>')
        for x, y in c:
            if follow.get(x) == sk:
                out.append(f'<circle cx="{px(x):.1f}" cy="{py(y):.1f}" r="2.2" fill="{colour}"/>')
        yl = h + 20 * i
        out.append(f'<rect x="{left}" y="{yl - 9}" width="14" height="4" fill="{colour}"/><text x="{left + 20}" y="{yl}">{name}</text>')
    out.append(f'<text x="{w - 20}" y="{h + 0}" text-anchor="end" fill="#555">dots: the skeleton followed</text>')
    out.append("</svg>")
    return "\n".join(out)


def main():
    args = sys.argv[1:]
    shade = 0
    if "--shade" in args:
        i = args.index("--shade")
        shade = int(args[i + 1])
        del args[i : i + 2]
    if len(args) != 3:
        sys.exit(__doc__)
    path, episode, out = args
    curves, followed = read(path, episode)
    with open(out, "w") as f:
        f.write(svg(curves, followed, f"{episode}: cost-to-go of every candidate skeleton", shade))
    print(f"{out}: {len(curves)} candidates, {len(followed)} states")


if __name__ == "__main__":
    main()
