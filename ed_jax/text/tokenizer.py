"""CLIP's byte-level BPE tokenizer on the Hugging Face `tokenizers` library.

The merge loop, byte-level mapping and pre-tokenisation regex run in `tokenizers`
(Rust); this module only reproduces the text clean-up of OpenAI's reference
`SimpleTokenizer` (ftfy, HTML unescaping, whitespace collapsing, lower-casing)
and the 77-token context layout of `clip.tokenize`:

    [<|startoftext|>] + bpe_ids + [<|endoftext|>] + [0] * padding

with over-long texts cut to their first 76 tokens followed by `<|endoftext|>`
(open_clip's behaviour).

Vocabularies are read from a path the user gives (OpenAI's
`bpe_simple_vocab_16e6.txt.gz`, a Hugging Face `tokenizer.json`, or a
`vocab.json` + `merges.txt` pair). OpenAI's vocabulary is not shipped: without
a path, `load_tokenizer` uses the small vocabulary this project trains on its
own description corpus (see `ed_jax.text.vocabulary`). `vocabulary_sha256`
identifies a vocabulary whatever file format it came in; `CLIP_VOCABULARY_SHA256`
is OpenAI's, which every CLIP text encoder was trained with.
"""

from __future__ import annotations

import functools
import gzip
import hashlib
import html
import json
import pathlib
import re
import unicodedata
import warnings
from collections.abc import Sequence

import numpy as np
from tokenizers import Regex, Tokenizer, decoders, models, pre_tokenizers

from ed_jax.errors import InputError

CONTEXT_LENGTH = 77
START_OF_TEXT = "<|startoftext|>"
END_OF_TEXT = "<|endoftext|>"
END_OF_WORD = "</w>"
# OpenAI keeps only the first 49152 - 256 - 2 merges of its file (vocabulary 49408).
OPENAI_NUM_MERGES = 49152 - 256 - 2
OPENAI_MERGES_FILENAME = "bpe_simple_vocab_16e6.txt.gz"
#: Token ids of OpenAI's vocabulary: the rows of every CLIP text encoder's token embedding.
CLIP_VOCAB_SIZE = 49408
#: `vocabulary_sha256` of OpenAI's vocabulary (its `bpe_simple_vocab_16e6.txt.gz`, or the same
#: vocabulary as Hugging Face `vocab.json` + `merges.txt` or `tokenizer.json`).
CLIP_VOCABULARY_SHA256 = "78b67c7d9c5c99d257b13d4225a54e869672d04864da9a4b9a98ff0b14f63e38"
BUNDLED_VOCABULARY = pathlib.Path(__file__).resolve().parent / "assets" / "ed_jax_bpe.txt.gz"

# OpenAI's pattern without the two special tokens: `tokenizers` extracts those itself.
_PRE_TOKEN_PATTERN = r"""'s|'t|'re|'ve|'m|'ll|'d|[\p{L}]+|[\p{N}]|[^\s\p{L}\p{N}]+"""
# The Unicode White_Space property, which is what `regex`'s `\s` (used by OpenAI) matches;
# Python's `re` `\s` would also match the separators \x1c-\x1f.
_WHITESPACE = re.compile(
    "[\t\n\x0b\x0c\r \x85\xa0\u1680\u2000-\u200a\u2028\u2029\u202f\u205f\u3000]+"
)
_PLAIN_ASCII = re.compile(r"[\t\n\r\x20-\x25\x27-\x7e]*")
_CURLY_QUOTES = str.maketrans({"\u2018": "'", "\u2019": "'", "\u201c": '"', "\u201d": '"'})


@functools.cache
def _fix_text():
    """ftfy.fix_text when installed (what OpenAI uses), otherwise a documented subset."""
    try:
        import ftfy

        return ftfy.fix_text
    except ImportError:
        warnings.warn(
            "ftfy is not installed: CLIP text clean-up falls back to NFC normalisation and "
            "quote uncurling only (`pip install ftfy` for exact CLIP behaviour on mojibake).",
            stacklevel=3,
        )
        return lambda text: unicodedata.normalize("NFC", text).translate(_CURLY_QUOTES)


def clean_text(text: str) -> str:
    """OpenAI CLIP's clean-up: ftfy, HTML unescape (twice), whitespace collapse, lower case.

    Args:
        text: raw text.

    Returns:
        The string the BPE sees, e.g. ``"  Mixed   CASE "`` -> ``"mixed case"``.
    """
    # ftfy is the slowest step and leaves plain ASCII without '&' (no entities) and without
    # control characters untouched (line breaks aside, which are collapsed below anyway).
    if not _PLAIN_ASCII.fullmatch(text):
        text = _fix_text()(text)
    text = html.unescape(html.unescape(text)).strip()
    return _WHITESPACE.sub(" ", text).strip().lower()


@functools.cache
def bytes_to_unicode() -> dict[int, str]:
    """GPT-2 / CLIP byte -> printable character map, in the order CLIP numbers its tokens."""
    printable = (
        list(range(ord("!"), ord("~") + 1))
        + list(range(ord("¡"), ord("¬") + 1))
        + list(range(ord("®"), ord("ÿ") + 1))
    )
    characters = printable[:]
    extra = 0
    for byte in range(256):
        if byte not in printable:
            printable.append(byte)
            characters.append(256 + extra)
            extra += 1
    return dict(zip(printable, map(chr, characters), strict=True))


def clip_vocabulary(merges: Sequence[tuple[str, str]]) -> dict[str, int]:
    """CLIP's token numbering for a merges list.

    256 byte characters, their 256 end-of-word forms, one token per merge, then
    `<|startoftext|>` and `<|endoftext|>` (so the end-of-text id is the largest,
    which OpenAI's encoder relies on when it pools at `argmax(tokens)`).
    """
    tokens = list(bytes_to_unicode().values())
    tokens += [token + END_OF_WORD for token in tokens]
    tokens += [left + right for left, right in merges]
    tokens += [START_OF_TEXT, END_OF_TEXT]
    vocabulary = {token: index for index, token in enumerate(tokens)}
    if len(vocabulary) != len(tokens):
        raise InputError(f"merges produce duplicate tokens ({len(tokens) - len(vocabulary)} dupes)")
    return vocabulary


def read_merges_file(
    path: str | pathlib.Path, max_merges: int | None = None
) -> list[tuple[str, str]]:
    """Reads an OpenAI-style merges file (`.txt` or `.txt.gz`, first line a header).

    Args:
        path: file path.
        max_merges: keep at most this many merges (OpenAI keeps 48,894).

    Returns:
        The merges in priority order, as (left, right) pairs.
    """
    path = pathlib.Path(path)
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", encoding="utf-8") as handle:
        lines = handle.read().split("\n")
    body = [line for line in lines[1:] if line]
    if max_merges is not None:
        body = body[:max_merges]
    merges = []
    for number, line in enumerate(body, start=2):
        parts = line.split()
        if len(parts) != 2:
            raise InputError(f"merges file {path}: line {number} is not 'left right': {line!r}")
        merges.append((parts[0], parts[1]))
    return merges


def write_merges_file(path: str | pathlib.Path, merges: Sequence[tuple[str, str]], header: str):
    """Writes merges in OpenAI's format (gzip when the name ends in `.gz`, reproducibly)."""
    path = pathlib.Path(path)
    text = "#" + header.lstrip("#") + "\n" + "".join(f"{a} {b}\n" for a, b in merges)
    if path.suffix == ".gz":
        # mtime=0 so that regenerating the vocabulary gives byte-identical files.
        with (
            open(path, "wb") as raw,
            gzip.GzipFile(filename="", fileobj=raw, mode="wb", mtime=0) as handle,
        ):
            handle.write(text.encode("utf-8"))
    else:
        path.write_text(text, encoding="utf-8")


def clip_backend(vocabulary: dict[str, int], merges: Sequence[tuple[str, str]]) -> Tokenizer:
    """A `tokenizers.Tokenizer` configured as CLIP's byte-level BPE (no clean-up, no specials)."""
    backend = Tokenizer(
        models.BPE(
            vocab=vocabulary,
            merges=list(merges),
            end_of_word_suffix=END_OF_WORD,
            unk_token=END_OF_TEXT,
            fuse_unk=False,
        )
    )
    backend.pre_tokenizer = pre_tokenizers.Sequence(
        [
            # Keep the matches, drop what lies between them (whitespace).
            pre_tokenizers.Split(Regex(_PRE_TOKEN_PATTERN), behavior="removed", invert=True),
            # use_regex=False: the split above is CLIP's; GPT-2's regex must not split again.
            pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=False),
        ]
    )
    backend.decoder = decoders.ByteLevel()
    backend.add_special_tokens([START_OF_TEXT, END_OF_TEXT])
    return backend


class ClipTokenizer:
    """CLIP tokenizer: text -> BPE ids -> fixed 77-token contexts.

    Attributes:
        backend: the `tokenizers.Tokenizer` doing pre-tokenisation and BPE.
        sot_id, eot_id, pad_id: ids of start-of-text, end-of-text and padding.
        context_length: tokens per encoded text (77 for CLIP).
        source: where the vocabulary came from (for logs and cache fingerprints).
    """

    def __init__(
        self,
        backend: Tokenizer,
        *,
        context_length: int = CONTEXT_LENGTH,
        pad_id: int = 0,
        source: str = "",
    ):
        if context_length < 2:
            raise InputError(f"context_length must be >= 2, got {context_length!r}")
        sot_id = backend.token_to_id(START_OF_TEXT)
        eot_id = backend.token_to_id(END_OF_TEXT)
        if sot_id is None or eot_id is None:
            raise InputError(f"vocabulary {source!r} lacks {START_OF_TEXT} or {END_OF_TEXT}")
        self.backend = backend
        self.sot_id = int(sot_id)
        self.eot_id = int(eot_id)
        self.pad_id = int(pad_id)
        self.context_length = int(context_length)
        self.source = source

    @property
    def vocab_size(self) -> int:
        """Number of token ids (including the two special tokens)."""
        return self.backend.get_vocab_size(with_added_tokens=True)

    def encode(self, text: str) -> list[int]:
        """BPE ids of one text, without start/end tokens or padding."""
        return self.backend.encode(clean_text(text), add_special_tokens=False).ids

    def count_tokens(self, text: str) -> int:
        """Context tokens the text needs: its BPE ids plus start and end of text."""
        return len(self.encode(text)) + 2

    def encode_batch(self, texts: Sequence[str], *, truncate: bool = True) -> np.ndarray:
        """Encodes texts into CLIP contexts.

        Args:
            texts: N strings (a single `str` is rejected: wrap it in a list).
            truncate: cut over-long texts to 76 tokens + end-of-text; when False an
                over-long text raises `ValueError` (as `clip.tokenize(truncate=False)`).

        Returns:
            int32 [N, context_length]: start-of-text, BPE ids, end-of-text, zeros.
        """
        if isinstance(texts, str):
            raise InputError(f"texts must be a sequence of strings, got the string {texts!r}")
        encodings = self.backend.encode_batch(
            [clean_text(text) for text in texts], add_special_tokens=False
        )
        out = np.full((len(texts), self.context_length), self.pad_id, dtype=np.int32)
        for row, (text, encoding) in enumerate(zip(texts, encodings, strict=True)):
            tokens = [self.sot_id, *encoding.ids, self.eot_id]
            if len(tokens) > self.context_length:
                if not truncate:
                    raise InputError(
                        f"texts[{row}] needs {len(tokens)} tokens, more than the context "
                        f"length {self.context_length}: {text[:60]!r}..."
                    )
                tokens = tokens[: self.context_length - 1] + [self.eot_id]
            out[row, : len(tokens)] = tokens
        return out

    def decode(self, ids: Sequence[int]) -> str:
        """Text of BPE ids, or of a context row, as OpenAI decodes it (end of word -> space).

        A leading start-of-text is dropped and a context is cut at its end-of-text (so its
        padding goes too); id 0 elsewhere is a real token ("!" in CLIP's vocabulary).
        """
        ids = [int(i) for i in ids]
        if ids and ids[0] == self.sot_id:
            ids = ids[1:]
        if self.eot_id in ids:
            ids = ids[: ids.index(self.eot_id)]
        return self.backend.decode(ids, skip_special_tokens=False).replace(END_OF_WORD, " ")

    @classmethod
    def from_merges_file(cls, path: str | pathlib.Path, **kwargs) -> ClipTokenizer:
        """From an OpenAI-style merges file (at most OpenAI's 48,894 merges are used)."""
        merges = read_merges_file(path, max_merges=OPENAI_NUM_MERGES)
        return cls(clip_backend(clip_vocabulary(merges), merges), source=str(path), **kwargs)

    @classmethod
    def from_vocab_and_merges(cls, vocab_path, merges_path, **kwargs) -> ClipTokenizer:
        """From Hugging Face CLIP `vocab.json` + `merges.txt` files."""
        vocabulary = json.loads(pathlib.Path(vocab_path).read_text(encoding="utf-8"))
        merges = read_merges_file(merges_path)
        return cls(clip_backend(vocabulary, merges), source=str(merges_path), **kwargs)

    @classmethod
    def from_tokenizer_json(cls, path: str | pathlib.Path, **kwargs) -> ClipTokenizer:
        """From a Hugging Face `tokenizer.json` (its own normaliser and pre-tokeniser are used)."""
        return cls(Tokenizer.from_file(str(path)), source=str(path), **kwargs)


def find_vocabulary(folder: str | pathlib.Path) -> pathlib.Path | None:
    """The vocabulary `load_tokenizer` reads from a folder, or None when it holds none.

    Looked for, in this order: `tokenizer.json`; `vocab.json` with `merges.txt` (the
    folder is returned: `load_tokenizer` reads both); OpenAI's `bpe_simple_vocab_16e6.txt.gz`.
    """
    folder = pathlib.Path(folder)
    if (folder / "tokenizer.json").is_file():
        return folder / "tokenizer.json"
    if (folder / "vocab.json").is_file() and (folder / "merges.txt").is_file():
        return folder
    if (folder / OPENAI_MERGES_FILENAME).is_file():
        return folder / OPENAI_MERGES_FILENAME
    return None


def vocabulary_sha256(tokenizer: ClipTokenizer) -> str:
    """SHA-256 of a tokenizer's token -> id map and merges, independent of its file format.

    OpenAI's merges file, Hugging Face `vocab.json` + `merges.txt` and a `tokenizer.json`
    of the same vocabulary give the same digest; a vocabulary that numbers or merges any
    token differently gives another.
    """
    vocabulary = tokenizer.backend.get_vocab(with_added_tokens=True)
    merges = json.loads(tokenizer.backend.to_str())["model"].get("merges", [])
    # `tokenizers` writes merges as [left, right] pairs (older versions: "left right").
    merges = [" ".join(m) if isinstance(m, list) else m for m in merges]
    payload = {"vocabulary": sorted(vocabulary.items(), key=lambda item: item[1]), "merges": merges}
    return hashlib.sha256(json.dumps(payload, ensure_ascii=False).encode("utf-8")).hexdigest()


def is_clip_vocabulary(tokenizer: ClipTokenizer) -> bool:
    """Whether the tokenizer holds OpenAI CLIP's vocabulary (the one CLIP weights need)."""
    return tokenizer.vocab_size == CLIP_VOCAB_SIZE and (
        vocabulary_sha256(tokenizer) == CLIP_VOCABULARY_SHA256
    )


def load_tokenizer(path: str | pathlib.Path | None = None, **kwargs) -> ClipTokenizer:
    """Loads a CLIP tokenizer.

    Args:
        path: None for the project's bundled description vocabulary; OpenAI's
            `bpe_simple_vocab_16e6.txt.gz` (or any merges `.txt[.gz]`); a Hugging Face
            `tokenizer.json`; or a directory holding one of `tokenizer.json`,
            `vocab.json` + `merges.txt`, or `bpe_simple_vocab_16e6.txt.gz`.
        **kwargs: `context_length`, `pad_id` for `ClipTokenizer`.

    Returns:
        The tokenizer.

    Raises:
        ValueError: the path does not exist or holds no known vocabulary format.
    """
    if path is None:
        return ClipTokenizer.from_merges_file(BUNDLED_VOCABULARY, **kwargs)
    path = pathlib.Path(path)
    if not path.exists():
        raise InputError(f"path: tokenizer vocabulary not found: {str(path)!r}")
    if path.is_dir():
        if (path / "tokenizer.json").is_file():
            return ClipTokenizer.from_tokenizer_json(path / "tokenizer.json", **kwargs)
        if (path / "vocab.json").is_file() and (path / "merges.txt").is_file():
            return ClipTokenizer.from_vocab_and_merges(
                path / "vocab.json", path / "merges.txt", **kwargs
            )
        if (path / OPENAI_MERGES_FILENAME).is_file():
            return ClipTokenizer.from_merges_file(path / OPENAI_MERGES_FILENAME, **kwargs)
        raise InputError(
            f"path: directory {str(path)!r} holds none of tokenizer.json, vocab.json + "
            f"merges.txt, {OPENAI_MERGES_FILENAME}"
        )
    if path.name.endswith(".json"):
        return ClipTokenizer.from_tokenizer_json(path, **kwargs)
    if path.name.endswith((".txt", ".txt.gz")):
        return ClipTokenizer.from_merges_file(path, **kwargs)
    raise InputError(f"path: unknown tokenizer file type {str(path)!r} (.txt[.gz] or .json)")
