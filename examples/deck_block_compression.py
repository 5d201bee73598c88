"""Unconfined compression of a cartilage-like block between frictionless plates, then a follower
pressure on one side.

    python examples/deck_block_compression.py
    warpknee solve examples/decks/block_compression.toml --out runs/deck-block_compression

Either runs the deck examples/decks/block_compression.toml (docs/decks.md documents every key) and writes
result.json and fields.vtu (open it in ParaView) to runs/deck-block_compression/.
"""

from pathlib import Path

from warpknee.deck.run import run_deck

DECK = Path(__file__).resolve().parent / "decks" / "block_compression.toml"


def main(out: str = "runs/deck-block_compression") -> dict:
    result = run_deck(DECK, out)
    force = result["reactions"]["bottom"]["force_N"][2]
    print(f"{result['title']}: {result['status']}; the bottom plate carries {force:.3f} N")
    return result


if __name__ == "__main__":
    main()
