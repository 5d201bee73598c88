"""Two blocks with non-matching meshes pressed together through a frictionless mortar contact pair.

    python examples/deck_stacked_blocks_contact.py
    warpknee solve examples/decks/stacked_blocks_contact.toml --out runs/deck-stacked_blocks_contact

Either runs the deck examples/decks/stacked_blocks_contact.toml (docs/decks.md documents every key) and writes
result.json and fields.vtu (open it in ParaView) to runs/deck-stacked_blocks_contact/.
"""

from pathlib import Path

from warpknee.deck.run import run_deck

DECK = Path(__file__).resolve().parent / "decks" / "stacked_blocks_contact.toml"


def main(out: str = "runs/deck-stacked_blocks_contact") -> dict:
    result = run_deck(DECK, out)
    c = result["contact"]["interface"]
    print(
        f"{result['title']}: {result['status']}; contact {c['force_magnitude_N']:.3f} N over "
        f"{c['area_mm2']:.2f} mm2, mean {c['mean_MPa']:.4f} MPa"
    )
    return result


if __name__ == "__main__":
    main()
