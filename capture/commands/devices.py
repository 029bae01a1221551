"""capture devices: list attached gloves (serial ports) and depth cameras."""
from __future__ import annotations

import argparse

NAME = "devices"
HELP = "list serial ports (gloves) and depth cameras"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="emit JSON")


def discover_all() -> dict:
    """Everything attached, by kind: the glove kinds' scans under ``serial``, the camera kinds'
    under ``cameras`` (both from the source table, drivers.sources). A scan that fails is
    listed under ``errors`` (a broken camera stack must not hide the gloves)."""
    from drivers.sources import SOURCES

    out = {"serial": [], "cameras": []}
    for role, key in (("glove", "serial"), ("camera", "cameras")):
        for kind in SOURCES.for_role(role):
            if kind.discover is None:
                continue
            try:
                out[key].extend(kind.discover())
            except Exception as e:
                out.setdefault("errors", []).append(f"{kind.name}: {e}")
    return out


def run(args) -> int:
    from capture import jsonout

    found = discover_all()
    if args.json:
        print(jsonout.dumps(found, indent=1))
        return 0
    print("serial ports (gloves):")
    if not found["serial"]:
        print("  none found (use 'emulated' for the virtual glove)")
    for p in found["serial"]:
        ids = f" [{p['vid']}:{p['pid']}]" if p.get("vid") else ""
        sn = f" serial {p['serial_number']}" if p.get("serial_number") else ""
        if p.get("by_id"):      # the stable name: the same whatever ttyUSBn it enumerates as
            print(f"  {p['by_id']}")
            print(f"      = {p['device']}  {p['description']}{ids}{sn}")
        else:
            print(f"  {p['device']}  {p['description']}{ids}{sn}")
    print("depth cameras:")
    if not found["cameras"]:
        print("  none found (use replay:PATH for a recorded or HOT sequence)")
    for c in found["cameras"]:
        print(f"  {c.get('id')}  {c.get('name', '')}  {c.get('state', '')}")
    for e in found.get("errors", []):
        print(f"  camera discovery failed: {e}")
    return 0
