"""``canmon info``: what the shipped (or another) model bundle is, after checking it (its JSON files and
sha256s, and the ONNX file's graph read without onnxruntime, so that it answers at once)."""

from __future__ import annotations

import argparse
import json
from typing import Any

from canmon.cli._common import define_arguments
from canmon.cli._model import add_model_argument


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="what the shipped (or another) model bundle holds, after checking it",
                       description="Check a model bundle (every part's sha256, the parts against each other, "
                                   "the CNN against its card) and print a short summary; --json prints the "
                                   "bundle's manifest and the CNN's full card.")
    p.set_defaults(func=_do_info)
    define_arguments(p, _add_arguments)


def _add_arguments(p: argparse.ArgumentParser) -> None:
    add_model_argument(p)
    p.add_argument("--json", action="store_true", help="print the manifest and the full model card as JSON")


def _percent(x: Any) -> str:
    return f"{100 * float(x):.2f} %" if isinstance(x, (int, float)) else "-"


def summary(choice: Any, card: dict[str, Any]) -> list[str]:
    """The human summary of a bundle (or a bare CNN) and its CNN's card."""
    spec = card.get("feature_spec", {})
    rate = float(card.get("sample_rate_hz", 100.0))
    window = int(card["window"])
    q = card.get("quantization") or {}
    quant = (f"{q.get('format', '?')}, {q.get('weights', '?')} weights, {q.get('activations', '?')} activations, "
             "quantized ops "
             f"{', '.join(q.get('op_types') or []) or 'none'}" if q else "float32")
    b = choice.bundle
    lines = []
    if b is not None:
        lines += [f"bundle      {b.path} ({b.name}, format {b.manifest.get('format_version')})",
                  f"engine      {b.engine}"]
    else:
        lines += [f"model       {choice.cnn} (a bare CNN, not a bundle)"]
    tail = spec.get("tail")
    lines += [f"cnn         {choice.cnn.name}: {len(card['classes'])} classes ({', '.join(card['classes'])})",
              f"window      {window} samples ({window / rate:g} s at {rate:g} Hz)"
              + (f", CWT planes of the last {tail} ({tail / rate:g} s)" if tail else ""),
              f"input       {' x '.join(str(d) for d in card.get('input', {}).get('shape', [])[1:])} "
              f"({', '.join(spec.get('planes', []))})",
              f"quantized   {quant}"]
    train = (card.get("data") or {}).get("train") or {}
    if train.get("windows"):
        acc = (card.get("metrics") or {}).get("overall")
        lines += [f"trained     on {train['windows']} labelled windows (seed {train.get('seed', '?')})"
                  + (f"; test accuracy {_percent(acc)}" if isinstance(acc, (int, float)) else "")]
    if b is None:  # a bare CNN: the residual model it was trained with, from its card
        r = card.get("residual")
        lines += [f"residual    {r.get('file', '?')} (step {r.get('step', '?')}), as trained" if isinstance(r, dict)
                  else "residual    none (the CNN takes no residual planes)"]
    if b is not None:
        res = b.residual.name if b.residual is not None else "none (bias and drift by the transient gate)"
        lines += [f"residual    {res}", f"lever       {b.lever.get('kind')}"]
        off = b.not_available
        lines += ["channels    " + ("all nine monitored" if not off else f"not available: {', '.join(off)}")]
        fit = b.fit
        if fit:
            lines += [f"fit         {fit.get('on', '?')}; by {fit.get('by', '?')}"]
        v = b.validation or {}
        camp = v.get("campaign") if isinstance(v.get("campaign"), dict) else None
        if camp:
            lines += [f"validation  {camp.get('faults')} faults: detection {_percent(camp.get('detection_rate'))}, "
                      f"isolation {_percent(camp.get('isolation_accuracy'))}; {camp.get('false_alarms_fault_free')} "
                      f"false alarms in {camp.get('fault_free_hours')} fault-free hours"]
            bounds = v.get("bounds")
            if isinstance(bounds, dict):
                lines += [f"            at {100 * bounds.get('confidence', 0):.0f} % confidence: at most "
                          f"{bounds.get('false_alarms_per_hour_upper')} false alarms an hour (target "
                          f"{bounds.get('target_false_alarms_per_hour')}: "
                          f"{'shown' if bounds.get('shows_target') else 'not shown, too few hours held out'})"]
    return lines


def _do_info(args: argparse.Namespace) -> int:
    from canmon.classifier import check_model
    from canmon.cli._model import resolve_model

    choice = resolve_model(args.model)
    card = check_model(choice.cnn)  # Classifier.load's checks, without starting onnxruntime
    if args.json:
        out: dict[str, Any] = {"card": card}
        if choice.bundle is not None:
            out = {"bundle": choice.bundle.manifest, **out}
        print(json.dumps(out, indent=2))
    else:
        print("\n".join(summary(choice, card)))
    return 0
