"""mzdpd.md"""
