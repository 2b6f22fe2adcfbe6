"""ltl stage: Spot-syntax LTL with finite-domain atoms, spec files, classification."""

from mbds_formal.ltl.ast import (
    AP,
    Arith,
    Atom,
    BinOp,
    BoolDomain,
    Bounded,
    Cmp,
    Const,
    Domain,
    EnumDomain,
    EnumLit,
    Formula,
    Int,
    IntRange,
    Not,
    Owner,
    Pos,
    Term,
    UnOp,
    Var,
    atoms,
    is_atom,
    subformulas,
)
from mbds_formal.ltl.classify import (
    Classification,
    GR1Kind,
    check_safety,
    classify,
    conjuncts,
    gr1_kind,
    is_state_formula,
    is_syntactic_guarantee,
    is_syntactic_safety,
    nnf,
)
from mbds_formal.ltl.parser import parse_formula
from mbds_formal.ltl.printer import atom_label, quote_name, term_to_string, to_string
from mbds_formal.ltl.spec import Spec, SpecFormula, Variable, load_spec, parse_spec

__all__ = [
    # AST
    "AP", "Arith", "Atom", "BinOp", "BoolDomain", "Bounded", "Cmp", "Const", "Domain",
    "EnumDomain", "EnumLit", "Formula", "Int", "IntRange", "Not", "Owner", "Pos", "Term",
    "UnOp", "Var", "atoms", "is_atom", "subformulas",
    # parsing and printing
    "parse_formula", "to_string", "term_to_string", "atom_label", "quote_name",
    # spec files
    "Spec", "SpecFormula", "Variable", "parse_spec", "load_spec",
    # classification
    "nnf", "is_syntactic_safety", "is_syntactic_guarantee", "check_safety", "gr1_kind",
    "GR1Kind", "Classification", "classify", "conjuncts", "is_state_formula",
]  # fmt: skip
