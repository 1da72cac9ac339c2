"""Free-form text prompt encoder: all-MiniLM-L6-v2 (a 6-layer BERT) in numpy, no torch.

The motion generator takes an optional text prompt ("walk, angry style", "a person waves with the
left hand"). This module turns prompts into sentence embeddings with the same maths as
sentence-transformers' all-MiniLM-L6-v2 pipeline -- BertModel -> mean pooling over the attention
mask -> L2 normalisation -- so it runs in the torch-free live runtime.

Weights: by default the committed int8 file ``models/weights/text/minilm_l6_int8.npz`` (made by
``python -m distill.export_text``; per-output-row symmetric int8 with float32 scales, dequantised
at load; the word-embedding table stays int8 in memory and rows are dequantised on lookup).
:meth:`TextEncoder.from_safetensors` runs the same forward on the original fp32 weights (the
reference the export and the tests compare against).

Empty prompt: a text that is empty or only whitespace encodes to the zero vector (384,), which
means "no text"; the generator treats it exactly like a dropped text condition. Every other
output row has unit L2 norm.

Long prompts: a text over ``MAX_TEXT_CHARS`` (1000, as :data:`rt.messages.MAX_TEXT_CHARS`) is
refused with a ValueError (a pasted file, not a prompt); a shorter one longer than the
``MAX_TOKENS`` window is cut to it, and :meth:`TextEncoder.cut_at` says where.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from collections.abc import Mapping
from pathlib import Path

import numpy as np

# --- defaults -----------------------------------------------------------------------------------
EMBED_DIM = 384  # all-MiniLM-L6-v2 hidden size = sentence embedding size
N_LAYERS = 6  # transformer blocks in the checkpoint
N_HEADS = 12  # attention heads (head dim 32)
LN_EPS = 1e-12  # BERT LayerNorm epsilon (config.json layer_norm_eps)
MAX_TOKENS = 128  # truncation incl. [CLS]/[SEP]; prompts are a sentence, the model trained at 128
MAX_TEXT_CHARS = 1000  # longer input is a mistake (a pasted file), not a prompt: refuse it loudly
CACHE_SIZE = 256  # LRU of prompt -> embedding; live use repeats a handful of prompts
MASK_NEG = -1e9  # additive attention bias for padding keys: exp() underflows to exactly 0
WEIGHTS_DIR = Path(__file__).resolve().parent / "weights" / "text"
WEIGHTS_FILE = "minilm_l6_int8.npz"
TOKENIZER_FILE = "tokenizer.json"
WEIGHTS_FORMAT = "dancingbox-minilm-int8-v1"  # __meta__["format"] in the .npz
_WORD = "embeddings.word_embeddings.weight"  # (30522, 384) token table, kept int8 in memory


def erf(x: np.ndarray) -> np.ndarray:
    """Error function, elementwise (Abramowitz & Stegun 7.1.26, |error| <= 1.5e-7).

    numpy has no erf; this rational approximation keeps GELU within ~1e-7 of the exact one.
    x: any shape, float32 or float64; returns the same shape and dtype.
    """
    a1, a2, a3, a4, a5 = 0.254829592, -0.284496736, 1.421413741, -1.453152027, 1.061405429
    s = np.sign(x)
    ax = np.abs(x)
    t = 1.0 / (1.0 + 0.3275911 * ax)
    poly = ((((a5 * t + a4) * t + a3) * t + a2) * t + a1) * t
    return (s * (1.0 - poly * np.exp(-ax * ax))).astype(x.dtype, copy=False)


def gelu(x: np.ndarray) -> np.ndarray:
    """Exact (erf) GELU, as BERT's hidden_act="gelu"; any shape."""
    return 0.5 * x * (1.0 + erf(x * np.float32(1.0 / np.sqrt(2.0))))


def layer_norm(x: np.ndarray, w: np.ndarray, b: np.ndarray, eps: float = LN_EPS) -> np.ndarray:
    """LayerNorm over the last axis; x (..., C), w and b (C,)."""
    mu = x.mean(-1, keepdims=True)
    var = np.square(x - mu).mean(-1, keepdims=True)
    return (x - mu) / np.sqrt(var + eps) * w + b


def dequantise(q: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """int8 (R, C) with per-row float32 scales (R,) -> float32 (R, C)."""
    return q.astype(np.float32) * scale.astype(np.float32)[:, None]


def _weights_from_npz(path: Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Committed int8 file -> (float32 tensors by HF name, int8 word table {"q", "scale"})."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(str(z["__meta__"]))
        if meta.get("format") != WEIGHTS_FORMAT:
            raise ValueError(f"{path}: unknown text-encoder weight format {meta.get('format')!r}")
        tensors: dict[str, np.ndarray] = {}
        for key in z.files:
            if key == "__meta__" or key.endswith(".scale") or key.startswith(_WORD):
                continue
            if key.endswith(".int8"):
                name = key[: -len(".int8")]
                tensors[name] = dequantise(z[key], z[name + ".scale"])
            else:
                tensors[key] = z[key].astype(np.float32)
        word = {"q": z[_WORD + ".int8"], "scale": z[_WORD + ".scale"].astype(np.float32)}
    return tensors, word


class TextEncoder:
    """Prompt strings -> (N, 384) float32 sentence embeddings (unit norm; zero row = no text)."""

    def __init__(self, tensors: Mapping[str, np.ndarray], word: Mapping[str, np.ndarray | None],
                 tokenizer_path: Path, cache_size: int = CACHE_SIZE) -> None:
        """tensors: float32 arrays under the HF BertModel names (without the word table);
        word: {"q": (30522, 384) table, "scale": (30522,) or None for an fp32 table}."""
        from tokenizers import Tokenizer  # runtime dep (no torch); local so import stays cheap

        self.tokenizer = Tokenizer.from_file(str(tokenizer_path))
        self.tokenizer.enable_truncation(max_length=MAX_TOKENS)
        self.tokenizer.enable_padding(pad_id=0, pad_token="[PAD]")  # pad to the batch's longest
        self._word_q = np.asarray(word["q"])
        self._word_scale = None if word["scale"] is None else np.asarray(word["scale"], np.float32)
        t = {k: np.ascontiguousarray(v, dtype=np.float32) for k, v in tensors.items()}
        self._pos = t["embeddings.position_embeddings.weight"]  # (512, 384)
        self._type0 = t["embeddings.token_type_embeddings.weight"][0]  # (384,) single segment
        self._ln0 = (t["embeddings.LayerNorm.weight"], t["embeddings.LayerNorm.bias"])
        self._layers = []
        for i in range(N_LAYERS):
            p = f"encoder.layer.{i}."
            att = p + "attention.self."
            # fused QKV: (384, 3*384) so one matmul gives q | k | v
            w_qkv = np.concatenate([t[att + n + ".weight"] for n in ("query", "key", "value")]).T
            b_qkv = np.concatenate([t[att + n + ".bias"] for n in ("query", "key", "value")])
            self._layers.append(dict(
                w_qkv=np.ascontiguousarray(w_qkv), b_qkv=b_qkv,
                w_o=np.ascontiguousarray(t[p + "attention.output.dense.weight"].T),
                b_o=t[p + "attention.output.dense.bias"],
                ln1=(t[p + "attention.output.LayerNorm.weight"],
                     t[p + "attention.output.LayerNorm.bias"]),
                w_in=np.ascontiguousarray(t[p + "intermediate.dense.weight"].T),  # (384, 1536)
                b_in=t[p + "intermediate.dense.bias"],
                w_out=np.ascontiguousarray(t[p + "output.dense.weight"].T),  # (1536, 384)
                b_out=t[p + "output.dense.bias"],
                ln2=(t[p + "output.LayerNorm.weight"], t[p + "output.LayerNorm.bias"]),
            ))
        self._cache: OrderedDict[str, np.ndarray] = OrderedDict()
        self._cache_size = cache_size
        self._lock = threading.Lock()

    # --- construction ---------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path | None = None, cache_size: int = CACHE_SIZE) -> TextEncoder:
        """Load the int8 weights: a folder holding minilm_l6_int8.npz + tokenizer.json (default:
        the committed models/weights/text/), or the .npz itself (tokenizer.json beside it)."""
        p = Path(path) if path is not None else WEIGHTS_DIR
        npz = p / WEIGHTS_FILE if p.is_dir() else p
        if not npz.is_file():
            raise FileNotFoundError(f"text-encoder weights not found: {npz}")
        tok = npz.parent / TOKENIZER_FILE
        if not tok.is_file():
            raise FileNotFoundError(f"tokenizer not found beside the weights: {tok}")
        tensors, word = _weights_from_npz(npz)
        return cls(tensors, word, tok, cache_size)

    @classmethod
    def from_safetensors(cls, model_dir: str | Path, cache_size: int = CACHE_SIZE) -> TextEncoder:
        """fp32 reference: the original checkpoint folder (model.safetensors + tokenizer.json)."""
        from safetensors.numpy import load_file

        model_dir = Path(model_dir)
        tensors = load_file(str(model_dir / "model.safetensors"))
        word = {"q": tensors.pop(_WORD).astype(np.float32), "scale": None}
        tensors.pop("embeddings.position_ids", None)
        return cls(tensors, word, model_dir / TOKENIZER_FILE, cache_size)

    # --- encoding -------------------------------------------------------------------------------
    def encode(self, texts: list[str]) -> np.ndarray:
        """texts: N prompts -> (N, 384) float32; unit-norm rows, zero rows for empty prompts.

        Raises TypeError for a non-string item, ValueError for a text over MAX_TEXT_CHARS.
        """
        if isinstance(texts, str):
            raise TypeError("encode() takes a list of strings, got a single str; wrap it: [text]")
        texts = list(texts)
        for i, s in enumerate(texts):
            if not isinstance(s, str):
                raise TypeError(f"texts[{i}] is {type(s).__name__}, expected str")
            if len(s) > MAX_TEXT_CHARS:
                raise ValueError(f"texts[{i}] is {len(s)} characters long; the limit is "
                                 f"MAX_TEXT_CHARS={MAX_TEXT_CHARS} (a prompt is a sentence, "
                                 "e.g. 'a person waves with the left hand')")
        out = np.zeros((len(texts), EMBED_DIM), np.float32)
        todo: list[int] = []
        with self._lock:
            for i, s in enumerate(texts):
                if not s.strip():
                    continue  # "no text": stays the zero row
                hit = self._cache.get(s)
                if hit is None:
                    todo.append(i)
                else:
                    self._cache.move_to_end(s)
                    out[i] = hit
        unique = list(dict.fromkeys(texts[i] for i in todo))  # a prompt twice in a batch: once
        if unique:
            emb = self._forward(unique)  # (U, 384)
            row = dict(zip(unique, emb, strict=True))
            for i in todo:
                out[i] = row[texts[i]]
            with self._lock:
                for s, e in row.items():
                    self._cache[s] = e.copy()
                    self._cache.move_to_end(s)
                while len(self._cache) > self._cache_size:
                    self._cache.popitem(last=False)
        return out

    def cut_at(self, text: str) -> int | None:
        """Where the token window (MAX_TOKENS) cuts ``text``: the number of its characters the
        model reads, or None when all of it fits. Texts are truncated silently by the
        tokenizer; callers use this to say so."""
        enc = self.tokenizer.encode(text)
        if not enc.overflowing:
            return None
        ends = [end for (_, end), special in zip(enc.offsets, enc.special_tokens_mask,
                                                 strict=True) if not special]
        return max(ends, default=0)

    def clear_cache(self) -> None:
        with self._lock:
            self._cache.clear()

    def _forward(self, texts: list[str]) -> np.ndarray:
        """Non-empty texts -> (B, 384) unit-norm embeddings (BERT -> masked mean -> L2)."""
        enc = self.tokenizer.encode_batch(texts)
        ids = np.array([e.ids for e in enc], np.int64)  # (B, T), T = longest in the batch
        mask = np.array([e.attention_mask for e in enc], np.float32)  # (B, T) 1 = token
        b, t = ids.shape
        h, d = N_HEADS, EMBED_DIM // N_HEADS
        word = self._word_q[ids].astype(np.float32)  # (B, T, 384)
        if self._word_scale is not None:
            word *= self._word_scale[ids][..., None]
        x = layer_norm(word + self._pos[:t] + self._type0, *self._ln0)  # (B, T, 384)
        bias = ((1.0 - mask) * MASK_NEG)[:, None, None, :].astype(np.float32)  # (B, 1, 1, T)
        inv_sqrt_d = np.float32(1.0 / np.sqrt(d))
        for L in self._layers:
            qkv = x @ L["w_qkv"] + L["b_qkv"]  # (B, T, 3*384)
            qkv = qkv.reshape(b, t, 3, h, d).transpose(2, 0, 3, 1, 4)  # (3, B, H, T, d)
            q, k, v = qkv[0], qkv[1], qkv[2]
            s = (q @ k.transpose(0, 1, 3, 2)) * inv_sqrt_d + bias  # (B, H, T, T)
            s = np.exp(s - s.max(-1, keepdims=True))
            p = s / s.sum(-1, keepdims=True)
            ctx = (p @ v).transpose(0, 2, 1, 3).reshape(b, t, EMBED_DIM)  # (B, T, 384)
            x = layer_norm(x + ctx @ L["w_o"] + L["b_o"], *L["ln1"])
            ff = gelu(x @ L["w_in"] + L["b_in"]) @ L["w_out"] + L["b_out"]  # (B, T, 384)
            x = layer_norm(x + ff, *L["ln2"])
        pooled = (x * mask[..., None]).sum(1) / np.maximum(mask.sum(1, keepdims=True), 1e-9)
        norm = np.linalg.norm(pooled, axis=-1, keepdims=True)
        return (pooled / np.maximum(norm, 1e-12)).astype(np.float32)  # (B, 384)
