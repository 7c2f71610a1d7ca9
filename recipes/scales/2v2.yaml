# 2 defenders against 2 attackers.
