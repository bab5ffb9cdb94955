"""Docstrings in the form the documentation site renders, one file at a time.

    python docs/scripts/fix_docstrings.py FILE... [--dry] [--anchors site/]

Sphinx roles (``:func:`x```, ``:class:`x``` …) become Markdown code spans, or
mkdocstrings cross-references ``[`x`][sphnn.x]`` where ``--anchors`` names a built
site (``make docs``) that has the target; the paper's LaTeX labels (eq. ``mat``,
Proposition ``prop:51`` …) become its equation, definition and proposition numbers
(as in docs/equations.md). Only string and comment tokens change; long lines are
re-wrapped within their paragraph; the file is re-read right before it is written.
tests/test_house.py fails while a role or a label is left.
"""

import io
import re
import sys as _sys
import tokenize
from pathlib import Path

ANCHORS: set[str] = set()


def load_anchors(site: Path) -> set[str]:
    found = set()
    for page in site.glob("api/**/*.html"):
        found.update(re.findall(r'id="(sphnn\.[\w.]+)"', page.read_text()))
    return found

EQ = {
    "a": 1, "a2": 2, "b": 3, "b2": 4, "lcsphs": 9, "cons": 12, "64": 17, "mio": 21,
    "nonmio": 22, "V": 24, "eisosd": 25, "35": 26, "sp": 27, "wp": 28, "81": 29, "calc": 30,
    "adcond": 31, "new": 33, "def": 34, "dsphs": 35, "eq:passive": 36, "motion": 37,
    "mat": 40, "loss": 41, "stoch_loss": 42, "stoch_loss_ddphnn": 44,
    "eq:pathwise_energy": 46, "eq:coisotropy": 47, "eq:ito_dynamics": 48, "eq:phs_drift": 49,
    "eq:ito_generator": 50, "eq:gen_H_with_y": 52, "eq:weak_energy_balance": 53,
    "eq:passivity_inequality": 54,
    # bare spellings used in claim strings
    "passivity_inequality": 54, "pathwise_energy": 46, "coisotropy": 47,
    "ito_generator": 50, "phs_drift": 49, "passive": 36,
}
THM = {"def:oc": "Definition 2", "def:oc2": "Definition 3", "prop31": "Proposition 1",
       "conv": "Theorem 1", "prop41": "Proposition 2", "def:passivity": "Definition 7",
       "prop:51": "Proposition 3", "def:dsphs": "Definition 8"}

ROLE = re.compile(r":(?:func|class|meth|mod|data|attr|obj|exc|py:\w+):`([^`]+)`")
LAB = r"``([A-Za-z0-9_:]+)``"
# a citation run: keyword, then labels separated by , / and
RUN = re.compile(
    r"(?P<kw>\b(?:eqs?\.|equations?|paper's|Definition|Proposition|Theorem))(?P<sep>\s+)"
    r"(?P<run>" + LAB + r"(?:(?:\s*,\s*|\s+and\s+|\s*/\s*)" + LAB + r")*)"
)
# bare labels in claim strings: "eq. adcond"
BARE = re.compile(r"\b(eqs?\.) (eq:[a-z_]+|adcond|passivity_inequality|pathwise_energy"
                  r"|wp|sp|calc|lcsphs)\b")


def module_of(path: Path) -> str:
    parts = list(path.resolve().with_suffix("").parts)
    parts = parts[len(parts) - parts[::-1].index("sphnn") - 1:]
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def resolve(target: str, module: str) -> str | None:
    t = target.lstrip("~.")
    cands = []
    if t.startswith("sphnn."):
        cands.append(t)
    pkg = module
    while pkg:
        cands.append(f"{pkg}.{t}")
        pkg = pkg.rpartition(".")[0]
    for c in cands:
        if c in ANCHORS:
            return c
    return None


def fix_roles(text: str, module: str, crossref: bool) -> str:
    def sub(m):
        target = m.group(1).strip()
        shown = target.lstrip("~")
        if target.startswith("~"):
            shown = shown.rsplit(".", 1)[-1]
        shown = shown.lstrip(".")
        if crossref:
            where = resolve(target, module)
            if where is not None:
                return f"[`{shown}`][{where}]"
        return f"`{shown}`"

    return ROLE.sub(sub, text)


def fix_labels(text: str) -> str:
    def run(m):
        kw, sep, body = m.group("kw"), m.group("sep"), m.group("run")

        def one(lm):
            lab = lm.group(1)
            if lab in THM:
                name = THM[lab]
                # "Definition ``def:x``" -> "Definition 8"
                return name.split()[1] if kw.startswith(name.split()[0]) else name
            if lab in EQ:
                return f"({EQ[lab]})"
            return lm.group(0)

        out = re.sub(LAB, one, body)
        if kw == "paper's" and out != body:
            return kw + sep + "eqs. " + out
        return kw + sep + out

    text = RUN.sub(run, text)
    # unambiguous prefixed labels anywhere
    def pref(lm):
        lab = lm.group(1)
        if lab in THM:
            return THM[lab]
        if lab.startswith("eq:") and lab in EQ:
            return f"eq. ({EQ[lab]})"
        return lm.group(0)

    text = re.sub(r"``((?:eq|def|prop):[A-Za-z0-9_]+)``", pref, text)
    text = BARE.sub(lambda m: f"{m.group(1)} ({EQ[m.group(2)]})", text)
    return text


def is_docstring(toks, i):
    j = i - 1
    while j >= 0 and toks[j].type in (tokenize.NL, tokenize.COMMENT):
        j -= 1
    prev_ok = j < 0 or toks[j].type in (tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT,
                                        tokenize.ENCODING)
    k = i + 1
    nxt_ok = k < len(toks) and toks[k].type in (tokenize.NEWLINE, tokenize.ENDMARKER)
    return prev_ok and nxt_ok


def transform(src: str, path: Path) -> str:
    module = module_of(path)
    cli = path.name.startswith("cli")
    toks = list(tokenize.generate_tokens(io.StringIO(src).readline))
    lines = src.splitlines(keepends=True)
    starts = [0]
    for ln in lines:
        starts.append(starts[-1] + len(ln))

    def off(rc):
        return starts[rc[0] - 1] + rc[1]

    edits = []
    for i, t in enumerate(toks):
        if t.type not in (tokenize.STRING, tokenize.COMMENT):
            continue
        old = t.string
        crossref = (t.type == tokenize.STRING and not cli and is_docstring(toks, i))
        new = fix_labels(fix_roles(old, module, crossref))
        if new != old:
            edits.append((off(t.start), off(t.end), old, new))
    out = src
    for a, b, old, new in reversed(edits):
        assert out[a:b] == old
        out = out[:a] + new + out[b:]
    return rewrap(src, out)


LIMIT = 100
NOSTART = re.compile(r"^([-*+#>|]|\d+\.|\w[\w\s-]*:$)")


def split_line(line):
    indent = re.match(r"\s*", line).group(0)
    body = line[len(indent):]
    comment = body.startswith("# ")
    lead = indent + ("# " if comment else "")
    if re.match(r"(- |\* )", body):
        lead = indent + "  "
    pieces = []
    cur = line
    while len(cur) > LIMIT:
        depth, tick, best = 0, False, None
        for i, ch in enumerate(cur):
            if ch == "`":
                tick = not tick
            elif not tick and ch == "[":
                depth += 1
            elif not tick and ch == "]":
                depth -= 1
            elif ch == " " and not tick and depth == 0 and i <= LIMIT and i > len(lead) + 10:
                rest = cur[i + 1:]
                if not NOSTART.match(rest):
                    best = i
        if best is None:
            break
        pieces.append(cur[:best])
        cur = lead + cur[best + 1:]
    pieces.append(cur)
    return pieces


def rewrap(src, out):
    old = set(src.splitlines())
    lines = out.split("\n")
    i = 0
    while i < len(lines):
        text = lines[i]
        if len(text) > LIMIT and text not in old:
            pieces = split_line(text)
            stripped = text.lstrip()
            quotes = text.count('"' * 3) + text.count("'" * 3)
            opens = stripped.startswith(('"' * 3, "'" * 3, 'r' + '"' * 3))
            closes = quotes - (1 if opens else 0) > 0
            if (len(pieces) > 1 and i + 1 < len(lines) and not stripped.startswith("#")
                    and not closes):
                nxt = lines[i + 1]
                ind = re.match(r"\s*", pieces[-1]).group(0)
                nbody = nxt[len(ind):]
                plain = (nxt.startswith(ind) and nbody and not nbody[0].isspace()
                         and not NOSTART.match(nbody) and not nbody.startswith(('"""', "'''")))
                if plain:
                    lines[i + 1] = ind + pieces[-1][len(ind):] + " " + nbody
                    lines[i:i + 1] = pieces[:-1]
                    i += len(pieces) - 1
                    continue
            lines[i:i + 1] = pieces
            i += len(pieces)
            continue
        i += 1
    return "\n".join(lines)


def fix(path: Path, dry: bool) -> None:
    for _ in range(3):
        src = path.read_text()
        out = transform(src, path)
        if out == src:
            print(f"{path}: unchanged")
            return
        if dry:
            import difflib
            _sys.stdout.writelines(difflib.unified_diff(src.splitlines(True), out.splitlines(True),
                                                         str(path), str(path), n=0))
            return
        compile(out, str(path), "exec")
        if path.read_text() == src:  # nobody wrote meanwhile
            path.write_text(out)
            print(f"{path}: rewritten")
            return
    print(f"{path}: kept changing, skipped")


def main():
    args = _sys.argv[1:]
    dry = "--dry" in args
    if "--anchors" in args:
        i = args.index("--anchors")
        ANCHORS.update(load_anchors(Path(args[i + 1])))
        del args[i:i + 2]
    for name in args:
        if name != "--dry":
            fix(Path(name), dry)


if __name__ == "__main__":
    main()
