"""capture info: what a session file holds."""
from __future__ import annotations

import argparse

NAME = "info"
HELP = "show a session's streams, frame counts, duration, rates, drops, extrinsics and metadata"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help="session file (.h5; a live or interrupted .partial works too)")
    p.add_argument("--json", action="store_true", help="one JSON object instead of text")
    p.add_argument("--events", action="store_true", help="list every event")


def run(args) -> int:
    return show(args.session, as_json=args.json, events=args.events)


def show(session, as_json: bool = False, events: bool = False) -> int:
    """Print what a session holds (text, or one JSON object); a file that is not a session is a
    one-line CommandError."""
    from capture import jsonout
    from capture.cli import CommandError
    from sessions.format import SessionFormatError
    from sessions.info import session_info

    try:
        d = session_info(session, events=events)
    except SessionFormatError as e:
        raise CommandError(str(e)) from None
    if as_json:
        print(jsonout.dumps(d, default=str))
        return 0
    for line in text_lines(d, events=events):
        print(line)
    return 0


def text_lines(d: dict, events: bool = False) -> list[str]:
    """The text report of a ``sessions.info.session_info`` dict (``event_log`` needed for
    ``events``)."""
    out = [f"{d['path']}  (session format {d['format_version']}, {d['state']}, "
           f"source {d['source'] or '-'}, software {d['software_version']})",
           f"  created    {d['created_utc']}",
           f"  duration   {d['duration_s']:.2f} s    size {d.get('file_bytes', 0) / 1e6:.1f} MB"]
    for name, st in d["streams"].items():
        rate = st.get("rate_hz")
        extra = ""
        if name == "camera":
            extra = f" {st.get('kind')}" + (f" {st['shape'][1]}x{st['shape'][0]}" if st.get("shape") else "")
        out.append(f"  {name:<8}   {st['frames']} frames{extra}, "
                   f"{'%.2f' % rate if rate else '-'} {'Hz' if name == 'glove' else 'fps'}, "
                   f"{st['dropped']} dropped, {st['seq_gaps']} missing by seq")
        lost = {k: v for k, v in (st.get("lost") or {}).items() if v}
        if lost:
            out.append("             lost: " + ", ".join(f"{k.replace('_', ' ')} {v}"
                                                      for k, v in lost.items()))
        if st.get("not_recorded"):
            out.append(f"             {st['not_recorded']} frames received but not recorded")
        if st.get("failed"):
            out.append(f"             FAILED: {st['failed']}")
        dec = st.get("decoder")
        if dec:
            out.append("             decoder: " + ", ".join(f"{k.replace('_', ' ')} {v}"
                                                         for k, v in dec.items()))
        if st.get("color"):
            out.append(f"             colour: {st['color']['frames']} frames "
                       f"({st['color']['codec']})")
    if "skew_ms" in d:
        out.append(f"  skew       median {d['skew_ms']['median_abs']:.1f} ms, max {d['skew_ms']['max_abs']:.1f} ms"
                   f" (time offset {d['time_offset_ns'] / 1e6:+.3f} ms, drift {d['drift_ppm']:g} ppm)")
    ext = d.get("extrinsics")
    if ext and "error" in ext:
        out.append(f"  extrinsics ERROR: {ext['error']}")
    elif ext:
        T = ext["T_world_camera"]
        res = ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                        for k, v in (ext.get("residual") or {}).items())
        out.append(f"  extrinsics {ext['method']}" + (f" ({res})" if res else "")
                   + f", camera at ({T[0][3]:+.3f}, {T[1][3]:+.3f}, {T[2][3]:+.3f}) m in the world"
                   + f", created {ext.get('created') or '-'}")
        out.append(f"             stored by {ext.get('stored_by') or '-'}")
    else:
        out.append("  extrinsics none (camera frame only; 'capture calibrate extrinsics ... --write')"
                   if "camera" in d["streams"] else "  extrinsics -")
    meta = {k: v for k, v in d["metadata"].items()
            if v not in ("", None) and not isinstance(v, (dict, list))}
    if meta:
        out.append("  metadata   " + ", ".join(f"{k}={v}" for k, v in meta.items()))
    for name, dev in d["devices"].items():
        keys = ("port", "device_path", "byte_order", "device_id", "mxid", "replay", "synthetic",
                "firmware", "rate_hz", "fps")
        out.append(f"  device     {name}: " + ", ".join(f"{k}={dev[k]}" for k in keys if k in dev))
    out.append("  events     " + (", ".join(f"{k} {n}" for k, n in d["events"].items()) or "-"))
    if d["markers"]:
        out.append("  markers    " + "; ".join(d["markers"]))
    if events:
        for e in d["event_log"]:
            out.append(f"    {e['t_ns'] / 1e9:14.3f}  {e['kind']:<10} {e['detail']}")
    if d["state"] == "recording":
        out.append("  note: not finalised (still recording, or interrupted: 'capture validate --repair')")
    return out
