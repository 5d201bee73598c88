"""Errors raised for bad decks: they name the file, the key and the value."""


class DeckError(ValueError):
    def __init__(self, file: str, key: str, value: object, message: str) -> None:
        self.file, self.key, self.value = file, key, value
        super().__init__(f"{file}: {key} = {value!r}: {message}")
