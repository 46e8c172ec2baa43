"""Which detector labels are placement targets, per placement variant (bin, bin-by-colour, person)."""
from __future__ import annotations

VARIANTS = ("bin", "bin-by-colour", "moving-bin", "person")
COLOURS = ("red", "green", "blue", "yellow", "orange", "purple", "white", "black")


def is_bin_label(label: str, place_cfg) -> bool:
    return label.startswith(place_cfg.bin_prefix)


def is_placement_label(label: str, place_cfg) -> bool:
    return is_bin_label(label, place_cfg) or label == place_cfg.person_label


def colour_of(label: str | None) -> str | None:
    """The colour word in a label such as 'cup_red' or 'red_cup' (None when it names no colour)."""
    if not label:
        return None
    for part in label.replace("-", "_").split("_"):
        if part in COLOURS:
            return part
    return None


def placement_labels_for(variant: str, classes: list[str], holding: str | None, place_cfg) -> list[str]:
    """Labels a placement Find looks for. Unlearned labels are kept so the failure names them."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown placement variant {variant!r}; expected one of {VARIANTS}")
    if variant == "person":
        return [place_cfg.person_label]
    bins = [c for c in classes if is_bin_label(c, place_cfg)]
    if variant == "bin-by-colour":
        colour = colour_of(holding)
        matching = [c for c in bins if colour_of(c) == colour] if colour else []
        return matching or ([f"{place_cfg.bin_prefix}_{colour}"] if colour else bins)
    return bins or [place_cfg.bin_prefix]
