"""The knee's main ligament bundles holding the tibia under a 150 N distraction, at full extension
and at 30 degrees.

    python examples/deck_knee_ligaments.py
    warpknee solve examples/decks/knee_ligaments.toml --out runs/deck-knee_ligaments

Either runs the deck examples/decks/knee_ligaments.toml (docs/decks.md documents every key) and writes
result.json and fields.vtu (open it in ParaView) to runs/deck-knee_ligaments/.
"""

from pathlib import Path

from warpknee.deck.run import run_deck

DECK = Path(__file__).resolve().parent / "decks" / "knee_ligaments.toml"


def main(out: str = "runs/deck-knee_ligaments") -> dict:
    result = run_deck(DECK, out)
    print(f"{result['title']}: {result['status']}")
    for name, spring in result["springs"].items():
        print(f"  {name:6s} {spring['force_N']:8.3f} N at strain {100 * spring['strain']:6.3f} %")
    return result


if __name__ == "__main__":
    main()
