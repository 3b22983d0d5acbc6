"""helpers: the thin package behind the book.

Modules (each chapter imports what it needs):
    geometry   projection, E and F, Sampson error, 8-point, RANSAC (chapter 1)
    models     one hookable interface for the organism, VGGT, DUSt3R, DA3 (chapter 3)
"""
