"""A cartilage slab with the depth-dependent fibril network, bonded to bone, under a pressure
patch.

    python examples/deck_cartilage_slab_network.py
    warpknee solve examples/decks/cartilage_slab_network.toml --out runs/deck-cartilage_slab_network

Either runs the deck examples/decks/cartilage_slab_network.toml (docs/decks.md documents every key) and writes
result.json and fields.vtu (open it in ParaView) to runs/deck-cartilage_slab_network/.
"""

from pathlib import Path

from warpknee.deck.run import run_deck

DECK = Path(__file__).resolve().parent / "decks" / "cartilage_slab_network.toml"


def main(out: str = "runs/deck-cartilage_slab_network") -> dict:
    result = run_deck(DECK, out)
    force = result["reactions"]["bone"]["force_N"][2]
    print(f"{result['title']}: {result['status']}; the bone carries {force:.3f} N")
    return result


if __name__ == "__main__":
    main()
