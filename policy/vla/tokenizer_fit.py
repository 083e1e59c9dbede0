"""Which tokenizer a CogACT checkpoint needs, where it comes from, and the check that the one given fits.

The released CogACT folders (CogACT-Small / Base / Large) ship no tokenizer. Their LLM is LLaMA-2 7B, whose
SentencePiece vocabulary has 32,000 pieces; the reference (Prismatic's LLaMa2LLMBackbone) adds one special token,
<PAD> (id 32,000), and pads the embedding matrix to a multiple of 64 rows:

    vocabulary = 32000 + 1 (<PAD>) = 32001   ->   embedding rows = ceil(32001 / 64) * 64 = 32064

So the tokenizer that fits is exactly the one of `meta-llama/Llama-2-7b-hf` (the files listed in TOKENIZER_FILES),
copied to a local folder: nothing is fetched from a hub here. A tokenizer with another vocabulary would map the
prompt to the wrong embedding rows and the model would run on gibberish without any error, which is why the size and
the <PAD> id are checked on load rather than trusted.

The same rule covers the small test models (`tiny_architecture(vocab_size=len(tokenizer))`): rows = the tokenizer's
size with <PAD>, rounded up to a multiple of 64, and <PAD> is the last id.
"""

from __future__ import annotations

from pathlib import Path

from policy.vla.config import LlamaSpec

#: the files a local Llama-2 tokenizer folder holds (tokenizer.model or tokenizer.json is the one that must exist)
TOKENIZER_FILES = ("tokenizer.model", "tokenizer.json", "tokenizer_config.json", "special_tokens_map.json")
TOKENIZER_SOURCE = "meta-llama/Llama-2-7b-hf"
EMBEDDING_MULTIPLE = 64


def padded_vocabulary(tokens_with_pad: int) -> int:
    """Embedding rows the reference allots to a tokenizer of `tokens_with_pad` tokens: the next multiple of 64."""
    return -(-tokens_with_pad // EMBEDDING_MULTIPLE) * EMBEDDING_MULTIPLE


def where_to_get_tokenizer() -> str:
    """One sentence for error messages: which files are needed and where they come from."""
    return (f"a local folder with the LLaMA-2 tokenizer of {TOKENIZER_SOURCE} ({TOKENIZER_FILES[0]} or "
            f"{TOKENIZER_FILES[1]}, with {TOKENIZER_FILES[2]} and {TOKENIZER_FILES[3]}); the released CogACT folders "
            "ship none and nothing is downloaded here: give it as cogact-serve --tokenizer DIR, "
            "cogact-train --tokenizer DIR, or policy.tokenizer in the robot YAML, or copy it into <checkpoint>/tokenizer/")


def check_tokenizer_fits(tokens_with_pad: int, pad_id: int, llm: LlamaSpec, tokenizer_dir: "str | Path") -> None:
    """ValueError unless this tokenizer is the one the checkpoint's LLM was trained with (size and <PAD> id)."""
    rows = padded_vocabulary(tokens_with_pad)
    if rows != llm.vocab_size or pad_id != llm.pad_token_id:
        expected = llm.vocab_size
        raise ValueError(
            f"tokenizer in {tokenizer_dir} does not fit this checkpoint: it has {tokens_with_pad} tokens with <PAD> "
            f"(<PAD> id {pad_id}), padded to {rows} embedding rows; the checkpoint's LLM has {expected} rows and "
            f"<PAD> id {llm.pad_token_id} (LLaMA-2: 32000 + <PAD> = 32001, padded to 32064). Use "
            + where_to_get_tokenizer()
        )
