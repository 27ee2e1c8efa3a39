"""mzdpd.pipeline"""
